"""Fuzzing every v2 decoder: whole-map messages, tiles, the assembler, codebook files with tables.

Contract: a decoder raises only ``MessageError`` subclasses (``CodebookFileError`` or
``CodebookMismatchError`` for files), never allocates from declared sizes it has not
checked, and a message that decodes re-encodes to exactly the same bytes.
"""

import json
import struct
import time

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from safetensors.numpy import save as save_safetensors

from support.byte_mutations import COMMON_KINDS, apply_common_mutation, refix_crc

from revqom_plugin.bitstream import (
    HEADER_BYTES_V2,
    MAGIC,
    TILE_HEADER_BYTES,
    CodebookFileError,
    CodebookMismatchError,
    CodebookRegistry,
    CodebookSet,
    MessageError,
    MessageTooLargeError,
    TileAssembler,
    codebook_file_bytes,
    decode_message,
    encode_frame,
    encode_message,
    encode_tiles,
    fit_tables,
    load_codebooks_bytes,
)
from revqom_plugin.codec.context_network import ContextNetworkModel, to_integer_network
from revqom_plugin.deploy.synthetic_codes import blob_map

FUZZ_MAX_SYMBOLS = 1 << 14  # keeps each case fast; the default limit has its own test


def _code_set(k: int, seed: int, network: bool = False) -> CodebookSet:
    """Codebooks [2, k, 4] with context tables (and an untrained context network)."""
    rng = np.random.default_rng(seed)
    maps = [blob_map(rng, k, 2, 12, 10, foreground=0.2, blob=(1, 3)) for _ in range(6)]
    tables = fit_tables(maps, k, 2, context=True, min_context_count=4)
    torch.manual_seed(seed)
    context = to_integer_network(ContextNetworkModel(k, 2, embed_dim=4, hidden_dim=8)) if network else None
    return CodebookSet(rng.standard_normal((2, k, 4)).astype(np.float32), tables, context)


SETS = [_code_set(16, 0), _code_set(4, 1), _code_set(16, 2, network=True)]
REGISTRY = CodebookRegistry()
for _i, _s in enumerate(SETS):
    REGISTRY.add(f"v{_i}", _s)


def _valid_messages() -> list[tuple[bytes, CodebookSet]]:
    rng = np.random.default_rng(5)
    out = []
    for code_set in SETS:
        k = code_set.codebook_size
        target = blob_map(rng, k, 2, 12, 10, foreground=0.2, blob=(1, 3))
        for coding in ("fixed", "entropy", "context", *(["network"] if code_set.network else [])):
            out.append((encode_frame(target, code_set, coding=coding, frame_id=3, agent_id=1), code_set))
            out.append((encode_frame(target, code_set, coding=coding, num_stages=1), code_set))
            group = None if coding == "network" else 1  # the network codes prefixes from stage 0
            for packet in encode_tiles(target, code_set, tile_size=(5, 4), coding=coding, stages_per_packet=group)[:4]:
                out.append((packet, code_set))
    return out


VALID = _valid_messages()


# header fields (offset, struct format) a forger may set, CRC recomputed
FIELDS = [(6, "B"), (7, "B"), (8, "B"), (9, "B"), (10, "H"), (12, "H"), (14, "H"), (16, "H"), (18, "H"),
          (20, "H"), (22, "H"), (24, "I"), (28, "H")]


@st.composite
def mutated_messages(draw: st.DrawFn) -> tuple[bytes, CodebookSet]:
    data, code_set = draw(st.sampled_from(VALID))
    data = bytearray(data)
    for _ in range(draw(st.integers(1, 4))):
        kind = draw(st.sampled_from([*COMMON_KINDS, "field", "payload"]))
        if kind in COMMON_KINDS:
            data = apply_common_mutation(draw, data, kind, TILE_HEADER_BYTES, 32)
        elif kind == "field" and len(data) >= TILE_HEADER_BYTES + 4:
            offset, fmt = draw(st.sampled_from(FIELDS))
            limit = {"B": 0xFF, "H": 0xFFFF, "I": 0xFFFFFFFF}[fmt]
            value = draw(st.one_of(st.integers(0, 3), st.integers(0, limit), st.just(limit)))
            struct.pack_into("<" + fmt, data, offset, value)
            data = bytearray(refix_crc(data))
        elif kind == "payload" and len(data) > TILE_HEADER_BYTES + 4:
            # adversarial payload (valid framing, CRC recomputed): random words for the ANS decoder
            header = HEADER_BYTES_V2 if not data[5] & 0x04 else TILE_HEADER_BYTES
            words = draw(st.binary(max_size=24))
            data = data[:header] + bytearray(words) + bytearray(4)
            struct.pack_into("<I", data, header - 4, len(words))
            data = bytearray(refix_crc(data))
    return bytes(data), code_set


def assert_contract(data: bytes, code_set: CodebookSet) -> None:
    for codebooks in (code_set, REGISTRY, None):
        try:
            message = decode_message(data, codebooks=codebooks, max_symbols=FUZZ_MAX_SYMBOLS)
        except MessageError:
            continue
        reference = codebooks if isinstance(codebooks, CodebookSet) else (
            REGISTRY.resolve(message.fingerprint) if codebooks is REGISTRY else None)
        assert encode_message(message, reference) == data
    assembler = TileAssembler(REGISTRY, 12, 10, max_symbols=FUZZ_MAX_SYMBOLS)
    assert assembler.add(data) in (True, False)
    result = assembler.result()
    assert result.valid.shape == (12, 10)


def test_valid_messages_pass_the_contract() -> None:
    for data, code_set in VALID:
        message = decode_message(data, codebooks=code_set)
        assert encode_message(message, code_set) == data
        assert_contract(data, code_set)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(mutated_messages())
def test_mutated_v2_messages(case: tuple[bytes, CodebookSet]) -> None:
    assert_contract(*case)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.binary(max_size=200))
def test_random_bytes_v2(data: bytes) -> None:
    assert_contract(data, SETS[0])
    assert_contract(MAGIC + b"\x02" + data, SETS[0])
    assert_contract(MAGIC + b"\x02" + bytes([data[0] & 0x07 if data else 0]) + data, SETS[1])
    assert_contract(MAGIC + b"\x02" + bytes([data[0] & 0x0F if data else 0]) + data, SETS[2])


@pytest.mark.slow
@settings(max_examples=10_000, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.one_of(mutated_messages(), st.binary(max_size=300).map(lambda b: (MAGIC + b"\x02" + b, SETS[0]))))
def test_fuzz_v2_decoders_10k_cases(case: tuple[bytes, CodebookSet]) -> None:
    assert_contract(*case)


def test_huge_declared_sizes_are_refused_fast() -> None:
    data, code_set = next((d, s) for d, s in VALID if d[5] == 0x01)  # whole map, entropy-coded
    forged = bytearray(data)
    struct.pack_into("<BBHHHHHHH", forged, 8, 0, 2, 4, 0xFFFF, 0xFFFF, 0, 0, 0xFFFF, 0xFFFF)
    start = time.perf_counter()
    with pytest.raises(MessageTooLargeError, match="symbols"):
        decode_message(refix_crc(forged), codebooks=code_set)
    assert time.perf_counter() - start < 0.5
    # a declared size at the default limit with an almost empty payload decodes (an
    # all-background map costs ~0 bits), in bounded time and memory
    struct.pack_into("<BBHHHHHHH", forged, 8, 0, 1, 4, 2048, 2048, 0, 0, 2048, 2048)
    start = time.perf_counter()
    try:
        decode_message(refix_crc(forged), codebooks=code_set)
    except MessageError:
        pass
    assert time.perf_counter() - start < 10.0


# ------------------------------------------------------------------- codebook files
def _file_variants() -> list[bytes]:
    out = []
    for code_set in SETS:
        out.append(codebook_file_bytes(code_set, {"name": "x"})[0])
        out.append(codebook_file_bytes(code_set.with_tables(fit_tables(np.ones((2, code_set.codebook_size)),
                                                                       code_set.codebook_size, 2)))[0])
        out.append(codebook_file_bytes(code_set.codebooks)[0])
    return out


FILES = _file_variants()


def _tensors_and_metadata(data: bytes) -> tuple[dict[str, np.ndarray], dict[str, str]]:
    from safetensors.numpy import load

    (length,) = struct.unpack_from("<Q", data)
    return load(data), json.loads(data[8 : 8 + length])["__metadata__"]


@st.composite
def mutated_files(draw: st.DrawFn) -> bytes:
    data = draw(st.sampled_from(FILES))
    kind = draw(st.sampled_from(["bytes", "tensor", "metadata", "drop"]))
    if kind == "bytes":
        buffer = bytearray(data)
        for _ in range(draw(st.integers(1, 4))):
            op = draw(st.sampled_from(["flip", "truncate", "overwrite", "extend"]))
            if op == "flip" and buffer:
                buffer[draw(st.integers(0, len(buffer) - 1))] ^= 1 << draw(st.integers(0, 7))
            elif op == "truncate":
                buffer = buffer[: draw(st.integers(0, len(buffer)))]
            elif op == "overwrite" and buffer:
                pos = draw(st.integers(0, len(buffer) - 1))
                chunk = draw(st.binary(min_size=1, max_size=8))
                buffer[pos : pos + len(chunk)] = chunk
            elif op == "extend":
                buffer += draw(st.binary(min_size=1, max_size=16))
        return bytes(buffer)
    tensors, metadata = _tensors_and_metadata(data)
    if kind == "tensor":
        name = draw(st.sampled_from(sorted(tensors)))
        array = tensors[name]
        op = draw(st.sampled_from(["value", "shape", "dtype", "huge"]))
        if op == "value" and array.size:
            flat = array.reshape(-1).copy()
            index = draw(st.integers(0, flat.size - 1))
            if array.dtype.kind == "f":
                flat[index] = draw(st.sampled_from([np.nan, np.inf, 0.0, 1e30, -1.0]))
            else:
                info = np.iinfo(array.dtype)
                flat[index] = draw(st.integers(int(info.min), int(info.max)))
            tensors[name] = flat.reshape(array.shape)
        elif op == "shape":
            tensors[name] = array.reshape(-1)[: max(0, array.size - draw(st.integers(0, 3)))]
        elif op == "dtype":
            tensors[name] = array.astype(draw(st.sampled_from([np.float64, np.int64, np.uint16, np.float32])))
        else:
            tensors[name] = np.zeros((draw(st.integers(0, 300)), 3), dtype=array.dtype)
    elif kind == "metadata":
        key = draw(st.sampled_from(sorted(metadata) + ["extra"]))
        metadata[key] = draw(st.one_of(st.text(max_size=8), st.integers(-5, 40).map(str),
                                       st.sampled_from(["1", "2", "3", "", "ff" * 16])))
    else:
        name = draw(st.sampled_from(sorted(tensors)))
        del tensors[name]
        if not tensors:
            tensors["other"] = np.zeros(1, dtype=np.float32)
    return save_safetensors(tensors, metadata=metadata)


def assert_file_contract(data: bytes) -> None:
    try:
        loaded = load_codebooks_bytes(data)
    except (CodebookFileError, CodebookMismatchError):
        return
    again = codebook_file_bytes(loaded.codebook_set, {k: v for k, v in loaded.metadata.items()})[0]
    assert load_codebooks_bytes(again).fingerprint == loaded.fingerprint


def test_valid_files_load() -> None:
    for data in FILES:
        loaded = load_codebooks_bytes(data)
        assert loaded.codebook_set.fingerprint == loaded.fingerprint
    assert load_codebooks_bytes(FILES[0]).fingerprint == SETS[0].fingerprint
    assert load_codebooks_bytes(FILES[0]).tables.has_context and load_codebooks_bytes(FILES[2]).tables is None


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.one_of(mutated_files(), st.binary(max_size=200)))
def test_mutated_codebook_files(data: bytes) -> None:
    assert_file_contract(data)


@pytest.mark.slow
@settings(max_examples=10_000, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.one_of(mutated_files(), st.binary(max_size=400)))
def test_fuzz_codebook_files_10k_cases(data: bytes) -> None:
    assert_file_contract(data)
