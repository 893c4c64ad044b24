"""Codebook synchronization: the registry and the revqom-codebook CLI."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from revqom_plugin.bitstream import (
    CodebookMismatchError,
    CodebookRegistry,
    CodebookSet,
    Message,
    TileAssembler,
    codebook_fingerprint,
    encode_frame,
    encode_message,
    encode_tiles,
    fit_tables,
    load_codebooks,
    save_codebooks,
    save_context_network,
)
from revqom_plugin.codec.context_network import ContextNetworkModel, to_integer_network
from revqom_plugin.deploy.codebook_cli import main as cli
from revqom_plugin.deploy.synthetic_codes import blob_map
from revqom_plugin.codec import ReVQomCodec
from support.wires import trained_codec, wire_of

ROOT = Path(__file__).resolve().parent.parent


def version(seed: int, tables: bool = True) -> CodebookSet:
    rng = np.random.default_rng(seed)
    books = rng.standard_normal((3, 64, 16)).astype(np.float32)
    return CodebookSet(books, fit_tables([blob_map(rng) for _ in range(2)], 64, 3) if tables else None)


def test_registry_versions_and_lookup(tmp_path) -> None:
    old, new, plain = version(1), version(2), version(3, tables=False)
    registry = CodebookRegistry()
    assert registry.add("v1", old) == old.fingerprint and registry.active.name == "v1"
    registry.add("v2", new)
    registry.add("plain", plain.codebooks, activate=False)
    assert registry.names() == ["v1", "v2", "plain"] and registry.active.name == "v2" and len(registry) == 3
    assert registry.find(old.fingerprint).name == "v1" and registry.find(new.fingerprint[:8]).name == "v2"
    assert registry.name_of(plain.fingerprint) == "plain" and registry.find(b"\x00" * 16) is None
    assert registry.resolve(old.fingerprint[:8]) is registry.get("v1").codebooks
    target = blob_map(np.random.default_rng(0))
    for code_set in (old, new):  # a receiver decodes both versions during a rollout
        message = registry.decode(encode_frame(target, code_set, coding="entropy"))
        assert np.array_equal(message.indices, target)
    v1 = encode_message(Message(64, 16, plain.fingerprint, target))
    assert np.array_equal(registry.decode(v1).indices, target)
    tiles = encode_tiles(target, old, tile_size=32)
    assembler = TileAssembler(registry, 128, 128)
    assert all(assembler.add(p) for p in tiles)
    assert assembler.result().codebooks is registry.get("v1").codebooks
    stranger = version(4)
    with pytest.raises(CodebookMismatchError) as info:
        registry.decode(encode_frame(target, stranger, coding="entropy"))
    assert info.value.received == stranger.fingerprint.hex() and info.value.expected == new.fingerprint.hex()
    assert "v1=" in str(info.value) and "v2=" in str(info.value)
    with pytest.raises(CodebookMismatchError) as info:
        registry.resolve(stranger.fingerprint[:8])
    assert info.value.expected == new.fingerprint[:8].hex()
    with pytest.raises(ValueError, match="already holds"):
        registry.add("v1", new)
    registry.add("v1", old)  # same content again: fine
    registry.add("v1", stranger, replace=True)
    assert registry.find(old.fingerprint) is None
    registry.remove("v2")
    assert registry.active.name == "v1"
    registry.activate("plain")
    assert registry.active.name == "plain"
    with pytest.raises(KeyError):
        registry.activate("nope")
    path = tmp_path / "rollout.safetensors"
    save_codebooks(path, new, {"name": "v2-file"})
    assert registry.add_file(path) == new.fingerprint and "v2-file" in registry
    assert registry.get("v2-file").metadata["format_version"] == "2"
    empty = CodebookRegistry()
    with pytest.raises(CodebookMismatchError, match="none"):
        empty.resolve(old.fingerprint)


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory) -> tuple[Path, ReVQomCodec]:
    torch.manual_seed(0)
    codec, x = trained_codec((2, 12, 12), channels=32, reduction=2, codebook_size=16, num_stages=2)
    folder = tmp_path_factory.mktemp("ckpt")
    state = {f"model.fusion.codec.{k}": v for k, v in codec.state_dict().items()}
    path = folder / "net_epoch1.pth"
    torch.save({"model": state}, path)
    np.save(folder / "maps.npy", codec.encode(x).numpy(), allow_pickle=False)
    return path, codec


def test_cli_export_inspect_diff(tmp_path, checkpoint, capsys) -> None:
    path, codec = checkpoint
    plain = tmp_path / "plain.safetensors"
    assert cli(["export", str(path), "-o", str(plain), "--name", "run1", "--meta", "note=x"]) == 0
    loaded = load_codebooks(plain)
    assert loaded.fingerprint == wire_of(codec).fingerprint() and loaded.tables is None
    assert loaded.metadata["name"] == "run1" and loaded.metadata["key"] == "model.fusion.codec.quantizer.codebooks"
    ema = tmp_path / "ema.safetensors"
    assert cli(["export", str(path), "-o", str(ema), "--prefix", "model.fusion.codec.", "--tables", "ema"]) == 0
    assert load_codebooks(ema).tables is not None
    ctx = tmp_path / "ctx.safetensors"
    maps = str(path.parent / "maps.npy")
    assert cli(["export", str(path), "-o", str(ctx), "--tables", "indices", "--indices", maps, "--context"]) == 0
    assert load_codebooks(ctx).tables.has_context
    capsys.readouterr()

    assert cli(["inspect", str(ctx)]) == 0
    text = capsys.readouterr().out
    assert "K=16 n_q=2 dim=16" in text and load_codebooks(ctx).fingerprint.hex() in text and "context model yes" in text
    assert cli(["inspect", str(plain), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert (info["codebook_size"], info["num_stages"], info["dim"], info["tables"]) == (16, 2, 16, None)

    network = to_integer_network(ContextNetworkModel(16, 2, embed_dim=4, hidden_dim=8))
    fitted = tmp_path / "network.safetensors"
    save_context_network(fitted, network, codebook_fingerprint(load_codebooks(ctx).codebooks))
    assert cli(["inspect", str(ctx), "--context_network", str(fitted), "--json"]) == 0
    described = json.loads(capsys.readouterr().out)["context_network"]
    assert described["digest"] == network.digest.hex() and described["num_stages"] == 2
    assert described["message_fingerprint"] == load_codebooks(ctx).codebook_set.with_network(network).fingerprint.hex()
    assert cli(["inspect", str(plain), "--context_network", str(fitted)]) == 0  # the same codewords, no tables
    assert "messages carry" in capsys.readouterr().out
    foreign = tmp_path / "foreign.safetensors"
    save_context_network(foreign, network, bytes(16))
    assert cli(["inspect", str(ctx), "--context_network", str(foreign)]) == 2
    assert "context network" in capsys.readouterr().err
    registry = CodebookRegistry()
    assert registry.add_file(ctx, context_network=fitted).hex() == described["message_fingerprint"]
    assert registry.resolve(bytes.fromhex(described["message_fingerprint"])).network is not None
    with pytest.raises(CodebookMismatchError):
        registry.add_file(ctx, name="other", context_network=foreign)

    assert cli(["diff", str(plain), str(plain)]) == 0
    assert "identical" in capsys.readouterr().out
    assert cli(["diff", str(plain), str(ema)]) == 1  # same codewords, tables only in one
    out = capsys.readouterr().out
    assert "0 codes differ" in out and "only in b" in out
    books = loaded.codebooks.copy()
    books[1, [3, 5]] += 0.25
    changed = tmp_path / "changed.safetensors"
    save_codebooks(changed, books)
    assert cli(["diff", str(plain), str(changed), "--json"]) == 1
    result = json.loads(capsys.readouterr().out)
    assert [row["codes_differing"] for row in result["stages"]] == [0, 2]
    assert result["stages"][1]["codes"] == [3, 5] and result["max_abs_diff"] == pytest.approx(0.25)
    assert cli(["diff", str(plain), str(changed), "--atol", "0.5"]) == 1  # fingerprints still differ
    assert "0 codes differ" in capsys.readouterr().out


def test_cli_errors(tmp_path, checkpoint, capsys) -> None:
    path, _ = checkpoint
    assert cli(["inspect", str(tmp_path / "missing.safetensors")]) == 2
    junk = tmp_path / "junk.safetensors"
    junk.write_bytes(b"\x07" * 40)
    assert cli(["inspect", str(junk)]) == 2
    assert cli(["export", str(path), "-o", str(tmp_path / "x"), "--prefix", "nope."]) == 2
    assert cli(["export", str(path), "-o", str(tmp_path / "x"), "--context"]) == 2
    assert cli(["export", str(path), "-o", str(tmp_path / "x"), "--meta", "fingerprint=1"]) == 2
    unsafe = tmp_path / "unsafe.pth"
    torch.save({"model": {"x": object()}}, unsafe)  # not loadable with weights_only=True
    assert cli(["export", str(unsafe), "-o", str(tmp_path / "x")]) == 2
    two = tmp_path / "two.pth"
    torch.save({"a.quantizer.codebooks": torch.zeros(1, 2, 2), "b.quantizer.codebooks": torch.zeros(1, 2, 2)}, two)
    assert cli(["export", str(two), "-o", str(tmp_path / "x")]) == 2
    assert "give --prefix" in capsys.readouterr().err
    assert cli(["frobnicate"]) == 2
    assert cli(["--help"]) == 0


def test_tool_script_runs(tmp_path) -> None:
    path = tmp_path / "c.safetensors"
    save_codebooks(path, version(5))
    out = subprocess.run([sys.executable, str(ROOT / "tools" / "revqom_codebook.py"), "inspect", str(path)],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0 and version(5).fingerprint.hex() in out.stdout
