"""The tools end to end on a tiny OPV2V folder: train, init_from, resume, infer, compare, DDP."""

from __future__ import annotations

import copy
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
import yaml

pytest.importorskip("opencood")

from revqom_plugin.experiments import compare  # noqa: E402
from revqom_plugin.opencood import inference, train  # noqa: E402
from revqom_plugin.opencood.shims import apply_compat_shims  # noqa: E402
from revqom_plugin.opencood.hypes import save_hypes  # noqa: E402

from support.opv2v import tiny_hypes, tiny_where2comm_hypes, write_tiny_opv2v  # noqa: E402

FAST = ["--epochs", "1", "--max_batches", "2", "--num_workers", "0", "--device", "cpu"]


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    apply_compat_shims()
    base = tmp_path_factory.mktemp("tools")
    root = base / "data"
    write_tiny_opv2v(root, "train", scenarios=1, frames=4, cavs=2, seed=3)
    write_tiny_opv2v(root, "validate", scenarios=1, frames=2, cavs=2, seed=4)
    raw = tiny_hypes("point_pillar_fcooper", root)
    raw["train_params"]["batch_size"] = 1
    raw["name"] = "tiny_fcooper"
    revqom = copy.deepcopy(raw)
    revqom["name"] = "tiny_fcooper_revqom"
    revqom["model"]["args"]["compression"] = "revqom"
    revqom["model"]["args"]["revqom"] = {"codebook_size": 16, "num_stages": 3}
    where2comm = tiny_where2comm_hypes(root, multi_scale=False, revqom=True)
    where2comm["train_params"]["batch_size"] = 1
    where2comm["model"]["args"]["where2comm_fusion"]["communication"]["threshold"] = 0.5
    paths = {"base": base, "raw": base / "raw.yaml", "revqom": base / "revqom.yaml",
             "where2comm": base / "where2comm_revqom.yaml"}
    save_hypes(raw, paths["raw"])
    save_hypes(revqom, paths["revqom"])
    save_hypes(where2comm, paths["where2comm"])
    return paths


def test_train_init_from_resume_infer_compare(files: dict[str, Path], capsys: pytest.CaptureFixture) -> None:
    base = files["base"]
    raw_dir, rvq_dir = base / "raw_model", base / "revqom_model"
    assert train.main(["--hypes_yaml", str(files["raw"]), "--out", str(raw_dir), *FAST]) == 0
    assert (raw_dir / "net_epoch1.pth").is_file() and (raw_dir / "config.yaml").is_file()
    assert list(raw_dir.glob("events.out.tfevents.*")), "no tensorboard log"

    capsys.readouterr()
    assert train.main(["--hypes_yaml", str(files["revqom"]), "--out", str(rvq_dir),
                       "--init_from", str(raw_dir), *FAST]) == 0
    printed = capsys.readouterr().out
    assert "new: 14 codec tensors" in printed
    config = yaml.safe_load((rvq_dir / "config.yaml").read_text())
    assert config["model"]["args"]["compression"] == "revqom"
    assert config["model"]["args"]["revqom"]["codebook_size"] == 16
    assert config["model"]["args"]["revqom"]["ema_alpha"] == 0.8  # resolved default
    fingerprints = json.loads((rvq_dir / "codebook_fingerprints.json").read_text())
    assert list(fingerprints) == ["rank0"] and len(fingerprints["rank0"]) == 1

    summaries = {}
    for name, model_dir in (("raw", raw_dir), ("revqom", rvq_dir)):
        assert inference.main(["--model_dir", str(model_dir), "--num_workers", "0", "--device", "cpu"]) == 0
        summary = json.loads((model_dir / "eval_summary.json").read_text())
        assert (model_dir / "eval.yaml").is_file()
        for key in ("ap30", "ap50", "ap70", "bits_per_pixel", "bytes_per_agent_frame", "compression_ratio",
                    "method", "num_frames"):
            assert key in summary, key
        assert summary["num_frames"] == 2
        assert all(math.isnan(summary[k]) or 0.0 <= summary[k] <= 1.0 for k in ("ap30", "ap50", "ap70"))
        summaries[name] = summary
    raw, rvq = summaries["raw"], summaries["revqom"]
    hw = raw["raw_bytes_per_agent_frame"] * 8 / (32 * 256)
    assert raw["codec"] == "raw" and raw["compression_ratio"] == 1.0
    assert raw["bytes_per_agent_frame"] == 32 * 256 * hw / 8
    message = 38 + math.ceil(hw * 3 * 4 / 8)
    assert rvq["bytes_per_agent_frame"] == message
    assert rvq["bits_per_pixel"] == pytest.approx(message * 8 / hw)
    assert rvq["compression_ratio"] == pytest.approx(raw["bytes_per_agent_frame"] / message)
    assert rvq["nominal_bits_per_pixel"] == 12 and rvq["K"] == 16

    capsys.readouterr()
    assert train.main(["--model_dir", str(rvq_dir), "--epochs", "2", "--max_batches", "1",
                       "--num_workers", "0", "--device", "cpu", "--no_validation"]) == 0
    assert "resuming from" in capsys.readouterr().out
    assert (rvq_dir / "net_epoch2.pth").is_file() and (rvq_dir / "train_state_epoch2.pth").is_file()

    out = base / "compare"
    assert compare.main([str(raw_dir), str(rvq_dir), "--out", str(out)]) == 0
    table = (out / "compare.md").read_text()
    assert "ReVQom (K=16, n_q=3)" in table and table.count("\n") == 4
    assert (out / "rate_accuracy.png").stat().st_size > 1000


def test_codec_warmup_holds_the_inherited_network_for_its_steps(files: dict[str, Path]) -> None:
    base = files["base"]
    raw_dir = base / "warmup_raw"
    assert train.main(["--hypes_yaml", str(files["raw"]), "--out", str(raw_dir), *FAST]) == 0
    raw = torch.load(raw_dir / "net_epoch1.pth", map_location="cpu")
    hypes = yaml.safe_load(files["revqom"].read_text())
    changed = {}
    for steps in (2, 1):  # FAST runs 2 steps: held for both, or for the first only
        hypes["model"]["args"]["revqom"]["codec_warmup_steps"] = steps
        save_hypes(hypes, base / f"warmup{steps}.yaml")
        out = base / f"warmup{steps}_model"
        assert train.main(["--hypes_yaml", str(base / f"warmup{steps}.yaml"), "--out", str(out),
                           "--init_from", str(raw_dir), *FAST]) == 0
        state = torch.load(out / "net_epoch1.pth", map_location="cpu")
        weights = [key for key in raw if key.endswith("weight") and "running" not in key]
        changed[steps] = [key for key in weights if not torch.equal(state[key], raw[key])]
        codec = [key for key in state if key not in raw]
        assert codec and all(".codec." in key for key in codec)
    assert changed[2] == []  # nothing inherited moved in two held steps
    assert len(changed[1]) > 10  # the second step trains the inherited network


def test_where2comm_with_revqom_is_counted_both_ways(files: dict[str, Path]) -> None:
    model_dir = files["base"] / "where2comm_revqom"
    assert train.main(["--hypes_yaml", str(files["where2comm"]), "--out", str(model_dir), *FAST,
                       "--no_validation"]) == 0
    summary = inference.evaluate(str(model_dir), num_workers=0, device_name="cpu")
    assert summary["codec"] == "revqom" and summary["K"] == 16
    pixels = summary["raw_bytes_per_agent_frame"] * 8 / (32 * 256)  # H * W of one map
    selected = summary["where2comm_selected_raw_bytes_per_agent_frame"] * 8 / (32 * 256)
    assert 0 <= selected <= pixels
    dense = 38 + math.ceil(pixels * 2 * 4 / 8)
    assert summary["dense_message_bytes_per_agent_frame"] == dense
    assert summary["bytes_per_agent_frame"] == pytest.approx((selected * 8 + pixels + 38 * 8) / 8)


def test_ddp_two_cpu_ranks_keep_identical_codebooks(files: dict[str, Path]) -> None:
    out = files["base"] / "ddp_model"
    env = {k: v for k, v in os.environ.items() if not k.startswith(("RANK", "WORLD_SIZE", "LOCAL_RANK", "MASTER_"))}
    torchrun = Path(sys.executable).with_name("torchrun")
    result = subprocess.run(
        [str(torchrun), "--standalone", "--nproc_per_node", "2", "-m", "revqom_plugin.opencood.train",
         "--hypes_yaml", str(files["revqom"]), "--out", str(out), "--epochs", "1", "--max_batches", "2",
         "--num_workers", "0", "--device", "cpu", "--no_validation"],
        capture_output=True, text=True, env=env, timeout=600,
    )
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    fingerprints = json.loads((out / "codebook_fingerprints.json").read_text())
    assert set(fingerprints) == {"rank0", "rank1"}
    assert fingerprints["rank0"] == fingerprints["rank1"]
    state = torch.load(out / "net_epoch1.pth", weights_only=True)
    assert bool(state["naive_compressor.codec.quantizer.initialized"])
