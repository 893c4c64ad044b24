"""Codebook files: every reserved metadata entry must be present and agree with the tensors."""

import json
import struct

import numpy as np
import pytest
from safetensors.numpy import load as load_tensors
from safetensors.numpy import save as save_tensors

from revqom_plugin.bitstream import (
    CodebookFileError,
    CodebookMismatchError,
    CodebookSet,
    codebook_file_bytes,
    fit_tables,
    load_codebooks_bytes,
)
from revqom_plugin.deploy.synthetic_codes import blob_map

RNG = np.random.default_rng(3)
CODEBOOKS = RNG.standard_normal((3, 16, 4)).astype(np.float32)  # [n_q, K, dim]
TABLES = fit_tables([blob_map(RNG, 16, 3, 12, 10, foreground=0.2, blob=(1, 3)) for _ in range(6)], 16, 3,
                    context=True, min_context_count=4)
PLAIN = codebook_file_bytes(CODEBOOKS, {"name": "plain"})[0]  # format_version 1
WITH_TABLES = codebook_file_bytes(CodebookSet(CODEBOOKS, TABLES), {"name": "tables"})[0]  # format_version 2


def parts(data: bytes) -> tuple[dict[str, np.ndarray], dict[str, str]]:
    (length,) = struct.unpack_from("<Q", data)
    return load_tensors(data), json.loads(data[8 : 8 + length])["__metadata__"]


def rewritten(data: bytes, drop: str | None = None, tensors: dict | None = None, **entries: str) -> bytes:
    """``data`` with metadata entry ``drop`` removed, ``entries`` set and ``tensors`` added."""
    stored, metadata = parts(data)
    metadata.pop(drop, None)
    return save_tensors({**stored, **(tensors or {})}, metadata={**metadata, **entries})


def test_valid_files_load_with_all_entries() -> None:
    plain, with_tables = load_codebooks_bytes(PLAIN), load_codebooks_bytes(WITH_TABLES)
    assert (plain.num_stages, plain.codebook_size, plain.dim) == (3, 16, 4) and plain.tables is None
    assert with_tables.tables.equals(TABLES) and with_tables.metadata["name"] == "tables"


@pytest.mark.parametrize("data", [PLAIN, WITH_TABLES], ids=["v1", "v2"])
@pytest.mark.parametrize("key", ["num_stages", "codebook_size", "dim", "format_version", "fingerprint"])
def test_a_missing_reserved_entry_is_named(data: bytes, key: str) -> None:
    with pytest.raises(CodebookFileError, match=f"missing metadata entry '{key}'"):
        load_codebooks_bytes(rewritten(data, drop=key))


@pytest.mark.parametrize("key", ["entropy_precision", "context_rows", "entropy_canary"])
def test_a_missing_table_entry_is_named(key: str) -> None:
    with pytest.raises(CodebookFileError, match=f"missing metadata entry '{key}'"):
        load_codebooks_bytes(rewritten(WITH_TABLES, drop=key))


@pytest.mark.parametrize("data", [PLAIN, WITH_TABLES], ids=["v1", "v2"])
@pytest.mark.parametrize("key, value", [("num_stages", "4"), ("codebook_size", "8"), ("dim", "5"), ("dim", "0")])
def test_a_size_that_disagrees_with_the_codebooks_is_refused(data: bytes, key: str, value: str) -> None:
    with pytest.raises(CodebookFileError, match=f"{key} = {value} does not match the codebooks"):
        load_codebooks_bytes(rewritten(data, **{key: value}))


@pytest.mark.parametrize("value", ["03", " 3", "+3", "3.0", "-3", "three", ""])
def test_a_size_must_be_a_canonical_decimal(value: str) -> None:
    with pytest.raises(CodebookFileError, match="num_stages .* is not a non-negative integer"):
        load_codebooks_bytes(rewritten(PLAIN, num_stages=value))


@pytest.mark.parametrize("data", [PLAIN, WITH_TABLES], ids=["v1", "v2"])
def test_an_unknown_tensor_is_refused(data: bytes) -> None:
    with pytest.raises(CodebookFileError, match=r"unknown tensors \['extra'\]"):
        load_codebooks_bytes(rewritten(data, tensors={"extra": np.zeros(2, dtype=np.float32)}))


def test_entropy_tables_or_their_entries_do_not_belong_in_a_version_1_file() -> None:
    freqs = {"entropy_freqs": TABLES.freqs}
    with pytest.raises(CodebookFileError, match=r"unknown tensors \['entropy_freqs'\] in a format_version 1"):
        load_codebooks_bytes(rewritten(PLAIN, tensors=freqs))
    with pytest.raises(CodebookFileError, match=r"entropy-table entries \['entropy_precision'\]"):
        load_codebooks_bytes(rewritten(PLAIN, entropy_precision="24"))


def test_a_wrong_fingerprint_is_reported_before_the_sizes() -> None:
    tensors, metadata = parts(PLAIN)
    del metadata["num_stages"]
    tampered = save_tensors({"codebooks": tensors["codebooks"] + 1}, metadata=metadata)
    with pytest.raises(CodebookMismatchError):
        load_codebooks_bytes(tampered)


def test_rewriting_a_loaded_file_without_tables_drops_the_table_entries() -> None:
    loaded = load_codebooks_bytes(WITH_TABLES)
    plain = load_codebooks_bytes(codebook_file_bytes(loaded.codebooks, loaded.metadata)[0])
    assert plain.tables is None and plain.metadata["format_version"] == "1" and plain.metadata["name"] == "tables"
    assert not {"entropy_precision", "context_rows", "entropy_canary"} & set(plain.metadata)
    again = load_codebooks_bytes(codebook_file_bytes(loaded.codebook_set, {**loaded.metadata, "dim": "99"})[0])
    assert again.metadata["dim"] == "4" and again.fingerprint == loaded.fingerprint  # reserved entries are rewritten
