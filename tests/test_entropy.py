"""Entropy coding (format v2): tables, fingerprints, round trips, coded sizes, codec integration."""

import numpy as np
import pytest
import torch

from revqom_plugin.bitstream import (
    FLAG_CONTEXT,
    FLAG_ENTROPY,
    OVERHEAD_BYTES_V2,
    CodebookMismatchError,
    CodebookSet,
    EntropyTables,
    EntropyTablesRequiredError,
    InconsistentMessageError,
    MessageV2,
    codebook_fingerprint,
    decode_message,
    encode_frame,
    encode_message,
    fit_tables,
    load_codebooks,
    order0_entropy_bits,
    quantize_probabilities,
    save_codebooks,
)
from revqom_plugin.deploy.synthetic_codes import blob_map, iid_map
from revqom_plugin.codec import ReVQomCodec
from support.wires import trained_codec, wire_of

K, NQ, DIM = 64, 3, 16


def codebooks(k: int = K, n_q: int = NQ, dim: int = DIM, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).standard_normal((n_q, k, dim)).astype(np.float32)


@pytest.fixture(scope="module")
def iid_set() -> tuple[CodebookSet, list[np.ndarray]]:
    rng = np.random.default_rng(1)
    tables = fit_tables([iid_map(rng, K, NQ) for _ in range(8)], K, NQ, context=True)
    return CodebookSet(codebooks(), tables), [iid_map(rng, K, NQ) for _ in range(8)]


@pytest.fixture(scope="module")
def blob_set() -> tuple[CodebookSet, list[np.ndarray]]:
    rng = np.random.default_rng(2)
    tables = fit_tables([blob_map(rng, K, NQ) for _ in range(16)], K, NQ, context=True)
    return CodebookSet(codebooks(), tables), [blob_map(rng, K, NQ) for _ in range(4)]


# --------------------------------------------------------------------- tables
def test_quantize_probabilities_rows_are_exact() -> None:
    rng = np.random.default_rng(0)
    probs = rng.random((5, 64)) ** 8  # very skewed, some ~0
    probs[0] = 0.0
    probs[0, 3] = 1.0
    freqs = quantize_probabilities(probs, 16)
    assert freqs.dtype == np.uint32 and freqs.min() >= 1
    assert np.all(freqs.astype(np.int64).sum(axis=1) == 1 << 16)
    assert np.array_equal(freqs, quantize_probabilities(probs, 16))
    assert freqs[0, 3] == (1 << 16) - 63
    with pytest.raises(ValueError):
        quantize_probabilities(np.zeros((2, 4)))
    with pytest.raises(ValueError):
        quantize_probabilities(np.ones(300), precision=8)


def test_fit_tables_from_usage_equals_fit_from_maps() -> None:
    rng = np.random.default_rng(0)
    maps = [iid_map(rng, 16, 2, 8, 8) for _ in range(3)]
    usage = np.stack([np.bincount(np.stack(maps)[:, s].ravel(), minlength=16) for s in range(2)])
    from_maps = fit_tables(maps, 16, 2)
    assert from_maps.equals(fit_tables(usage, 16, 2))
    assert from_maps.equals(fit_tables(torch.from_numpy(np.stack(maps)), 16, 2))  # a torch batch
    assert from_maps.equals(fit_tables(iter(maps), 16, 2))
    assert not from_maps.has_context
    with pytest.raises(ValueError, match="index maps"):
        fit_tables(usage, 16, 2, context=True)
    with pytest.raises(ValueError, match="stages"):
        fit_tables(maps, 16, 3)
    with pytest.raises(ValueError, match="out of range"):
        fit_tables([np.full((2, 2, 2), 16)], 16, 2)
    with pytest.raises(ValueError):
        fit_tables(usage, 16, 2, smoothing=0.0)


def test_entropy_tables_validation() -> None:
    good = fit_tables(np.ones((2, 8)), 8, 2, precision=12)
    assert good.codebook_size == 8 and good.num_stages == 2 and good.precision == 12
    bad = good.freqs.copy()
    bad[0, 0] += 1
    with pytest.raises(ValueError, match="sum"):
        EntropyTables(bad, 12)
    zero = good.freqs.copy()
    zero[0, 0], zero[0, 1] = 0, zero[0, 1] + zero[0, 0]
    with pytest.raises(ValueError, match="1..2"):
        EntropyTables(zero, 12)
    with pytest.raises(ValueError, match="precision"):
        EntropyTables(good.freqs, 30)
    with pytest.raises(ValueError, match="power of two"):
        EntropyTables(quantize_probabilities(np.ones((1, 6)), 12), 12)
    row = quantize_probabilities(np.ones((2, 8)), 12)
    for keys, match in [
        ([[0, 1, 2], [0, 1, 2]], "sorted"), ([[0, 2, 1], [0, 1, 2]], "sorted"), ([[0, -1, -1], [1, 0, 0]], "order-0"),
        ([[2, 0, 0], [0, 0, 1]], "stage"), ([[0, 9, 0], [0, 0, 1]], "prev and up"),
    ]:
        with pytest.raises(ValueError, match=match):
            EntropyTables(good.freqs, 12, np.array(keys, dtype=np.int32), row)
    with pytest.raises(ValueError, match="together"):
        EntropyTables(good.freqs, 12, np.zeros((0, 3), dtype=np.int32), None)
    empty = EntropyTables(good.freqs, 12, np.zeros((0, 3), dtype=np.int32), np.zeros((0, 8), dtype=np.uint32))
    assert empty.has_context and empty.num_context_rows == 0


def test_context_fallback_order() -> None:
    freqs = quantize_probabilities(np.ones((1, 4)), 12)
    keys = np.array([[0, -1, 2], [0, 1, -1], [0, 1, 2]], dtype=np.int32)
    rows = quantize_probabilities(np.eye(4)[[0, 1, 2]] + 0.01, 12)
    tables = EntropyTables(freqs, 12, keys, rows)
    row_map, probabilities = tables.context_model(0)
    assert probabilities.shape == (4, 4)
    assert row_map[1, 2] == 2  # full context
    assert row_map[1, 0] == 1 and row_map[1, 4] == 1  # (prev, any) beats (any, up)
    assert row_map[3, 2] == 0 and row_map[4, 2] == 0  # (any, up)
    assert row_map[0, 0] == 3 and row_map[4, 4] == 3  # order-0


# ------------------------------------------------------------------ fingerprints
def test_fingerprint_v1_without_tables_and_v2_with_tables() -> None:
    books = codebooks()
    plain = CodebookSet(books)
    assert plain.fingerprint == codebook_fingerprint(books)
    tables = fit_tables(np.ones((NQ, K)), K, NQ)
    with_tables = CodebookSet(books, tables)
    assert with_tables.fingerprint != plain.fingerprint
    freqs = tables.freqs.copy()
    freqs[1, 0] += 1
    freqs[1, 1] -= 1
    assert CodebookSet(books, EntropyTables(freqs, tables.precision)).fingerprint != with_tables.fingerprint
    empty_context = EntropyTables(tables.freqs, tables.precision, np.zeros((0, 3), np.int32), np.zeros((0, K), np.uint32))
    assert CodebookSet(books, empty_context).fingerprint != with_tables.fingerprint
    with pytest.raises(ValueError, match="tables are for"):
        CodebookSet(books[:2], tables)


def test_receiver_with_other_tables_refuses(iid_set) -> None:
    code_set, maps = iid_set
    other = code_set.with_tables(fit_tables(np.ones((NQ, K)), K, NQ))
    for coding in ("fixed", "entropy"):
        data = encode_frame(maps[0], code_set, coding=coding)
        with pytest.raises(CodebookMismatchError) as info:
            decode_message(data, codebooks=other)
        assert info.value.received == code_set.fingerprint.hex()
        assert info.value.expected == other.fingerprint.hex()


# ------------------------------------------------------------------- round trips
@pytest.mark.parametrize("k, n_q, h, w", [(2, 1, 1, 1), (4, 2, 3, 5), (64, 3, 17, 9), (256, 2, 8, 8), (1024, 1, 4, 6)])
def test_fixed_and_entropy_round_trips_give_identical_indices(k: int, n_q: int, h: int, w: int) -> None:
    rng = np.random.default_rng(k + n_q)
    maps = [iid_map(rng, k, n_q, h, w, p0=0.9) for _ in range(4)]
    code_set = CodebookSet(codebooks(k, n_q, 4), fit_tables(maps[:3], k, n_q, context=True))
    target = maps[3]
    decoded = {}
    for coding in ("fixed", "entropy", "context"):
        data = encode_frame(target, code_set, coding=coding, frame_id=7, agent_id=3)
        assert data[4] == 2 and bool(data[5] & FLAG_ENTROPY) == (coding != "fixed")
        assert bool(data[5] & FLAG_CONTEXT) == (coding == "context")
        message = decode_message(data, codebooks=code_set)
        assert isinstance(message, MessageV2) and (message.frame_id, message.agent_id) == (7, 3)
        assert message.indices.dtype == (np.uint8 if k <= 256 else np.int16)  # the smallest that holds K
        decoded[coding] = message.indices
        assert encode_message(message, code_set) == data  # canonical
        assert encode_frame(target, code_set, coding=coding, frame_id=7, agent_id=3) == data  # deterministic
    assert np.array_equal(decoded["fixed"], target)
    assert np.array_equal(decoded["entropy"], target)
    assert np.array_equal(decoded["context"], target)


def test_large_codebook_order0() -> None:
    rng = np.random.default_rng(5)
    k = 65536
    target = iid_map(rng, k, 1, 4, 4, p0=0.5)
    code_set = CodebookSet(codebooks(k, 1, 1), fit_tables(target, k, 1))
    data = encode_frame(target, code_set, coding="entropy")
    decoded = decode_message(data, codebooks=code_set).indices
    assert np.array_equal(decoded, target) and decoded.dtype == np.int32  # codes up to 65535: no int16
    with pytest.raises(ValueError, match="K <= 1024"):
        fit_tables(target, k, 1, context=True)


def test_v1_still_decodes_and_v2_fixed_needs_no_tables(iid_set) -> None:
    code_set, maps = iid_set
    from revqom_plugin.bitstream import Message

    v1 = encode_message(Message(K, DIM, code_set.fingerprint, maps[0]))
    assert v1[4] == 1 and np.array_equal(decode_message(v1).indices, maps[0])
    assert np.array_equal(decode_message(v1, codebooks=code_set).indices, maps[0])
    fixed = encode_frame(maps[0], code_set, coding="fixed")
    assert len(fixed) == OVERHEAD_BYTES_V2 + 128 * 128 * 18 // 8
    assert np.array_equal(decode_message(fixed).indices, maps[0])
    coded = encode_frame(maps[0], code_set, coding="entropy")
    with pytest.raises(EntropyTablesRequiredError):
        decode_message(coded)
    with pytest.raises(InconsistentMessageError, match="tables"):
        # same fingerprint but the tables withheld: impossible unless forged, still refused
        class Forged:
            def resolve(self, fingerprint):
                return CodebookSet(code_set.codebooks)

        decode_message(coded, codebooks=Forged())


def test_encode_errors(iid_set) -> None:
    code_set, maps = iid_set
    with pytest.raises(ValueError, match="tables"):
        encode_frame(maps[0], CodebookSet(code_set.codebooks), coding="entropy")
    with pytest.raises(ValueError, match="coding"):
        encode_frame(maps[0], code_set, coding="zip")
    with pytest.raises(ValueError, match="out of range"):
        encode_frame(np.full((3, 2, 2), K), code_set)
    with pytest.raises(ValueError, match="num_stages"):
        encode_frame(maps[0], code_set, num_stages=4)


# ------------------------------------------------------------------ coded sizes
def test_coded_size_within_3_percent_of_table_entropy(iid_set) -> None:
    code_set, maps = iid_set
    tables = code_set.tables
    pixels = 128 * 128
    coded_bits = ideal_bits = 0.0
    for target in maps:
        data = encode_frame(target, code_set, coding="entropy")
        payload_bits = (len(data) - OVERHEAD_BYTES_V2) * 8
        ideal = tables.code_length_bits(target)
        assert payload_bits <= 1.03 * ideal  # vs the cross-entropy under the shipped tables
        coded_bits += payload_bits
        ideal_bits += ideal
    table_entropy = float(tables.entropy_bits().sum()) * pixels * len(maps)
    assert abs(coded_bits / table_entropy - 1) < 0.03, (coded_bits, table_entropy)
    empirical = sum(order0_entropy_bits(m, K) for m in maps)
    assert coded_bits <= 1.03 * empirical + 64 * len(maps)


def test_background_dominated_maps_are_much_smaller_than_fixed_rate(iid_set) -> None:
    code_set, maps = iid_set
    fixed = encode_frame(maps[0], code_set, coding="fixed")
    coded = encode_frame(maps[0], code_set, coding="entropy")
    bpp = len(coded) * 8 / (128 * 128)
    assert len(fixed) * 8 / (128 * 128) > 18.0
    assert bpp * 4 <= 18.0, bpp  # measured ~1.14 bpp at p0 = 0.97, header included
    assert len(fixed) / len(coded) >= 4


def test_context_model_beats_order0_on_correlated_maps(blob_set) -> None:
    code_set, maps = blob_set
    for target in maps:
        order0 = encode_frame(target, code_set, coding="entropy")
        context = encode_frame(target, code_set, coding="context")
        assert len(context) <= len(order0)
        assert len(context) <= 0.7 * len(order0)  # measured ~0.35x on these maps
        assert len(encode_frame(target, code_set, coding="auto")) == min(len(order0), len(context))


def test_context_model_falls_back_on_uncorrelated_maps(iid_set) -> None:
    code_set, maps = iid_set
    assert code_set.tables.num_context_rows < 20  # MDL keeps (almost) no rows on i.i.d. data
    for target in maps[:2]:
        order0 = encode_frame(target, code_set, coding="entropy")
        context = encode_frame(target, code_set, coding="context")
        assert len(context) <= 1.02 * len(order0)


def test_context_rows_wider_than_one_decoder_call_round_trip() -> None:
    # 1100 columns x K = 256 probabilities exceed the 2**18 entries popped per coder call
    rng = np.random.default_rng(9)
    maps = [blob_map(rng, 256, 2, 3, 1100, foreground=0.2, blob=(1, 3)) for _ in range(4)]
    code_set = CodebookSet(codebooks(256, 2, 4), fit_tables(maps[:3], 256, 2, context=True, min_context_count=4))
    assert code_set.tables.num_context_rows > 0
    data = encode_frame(maps[3], code_set, coding="context")
    assert data[5] & FLAG_CONTEXT and np.array_equal(decode_message(data, codebooks=code_set).indices, maps[3])


def test_auto_falls_back_to_fixed_rate_when_tables_do_not_fit(iid_set) -> None:
    code_set, _ = iid_set
    uniform = np.random.default_rng(3).integers(0, K, size=(NQ, 32, 32))
    auto = encode_frame(uniform, code_set, coding="auto")
    assert auto == encode_frame(uniform, code_set, coding="fixed")
    assert len(encode_frame(uniform, code_set, coding="entropy")) > len(auto)


# ------------------------------------------------------------------ files, codec
def test_codebook_file_with_tables_round_trip(tmp_path, blob_set) -> None:
    code_set, _ = blob_set
    path = tmp_path / "v2.safetensors"
    assert save_codebooks(path, code_set, {"name": "blob"}) == code_set.fingerprint
    loaded = load_codebooks(path)
    assert loaded.metadata["format_version"] == "2" and loaded.metadata["name"] == "blob"
    assert loaded.tables.equals(code_set.tables) and loaded.codebook_set.fingerprint == code_set.fingerprint
    from safetensors.numpy import load as load_tensors
    from safetensors.numpy import save as save_tensors

    from revqom_plugin.bitstream import CodebookFileError, load_codebooks_bytes

    assert len(loaded.metadata["entropy_canary"]) == 32
    tensors = load_tensors(path.read_bytes())
    forged = dict(loaded.metadata, entropy_canary="0" * 32)  # as written by an incompatible coder
    with pytest.raises(CodebookFileError, match="canary"):
        load_codebooks_bytes(save_tensors(tensors, metadata=forged))
    plain = tmp_path / "v1.safetensors"
    save_codebooks(plain, code_set.codebooks)
    loaded_plain = load_codebooks(plain)
    assert loaded_plain.metadata["format_version"] == "1" and loaded_plain.tables is None
    assert loaded_plain.fingerprint == codebook_fingerprint(code_set.codebooks)


def test_codec_entropy_coded_messages_decode_to_the_same_features(tmp_path) -> None:
    codec, x = trained_codec((3, 16, 16), codebook_size=16, num_stages=2)
    plain_fingerprint = wire_of(codec).fingerprint()
    reference = wire_of(codec).decompress(wire_of(codec).compress(x))
    tables = wire_of(codec).fit_entropy_tables(codec.encode(x), context=True)
    assert tables.has_context and wire_of(codec).fingerprint() != plain_fingerprint
    for coding in ("fixed", "entropy", "context", "auto"):
        messages = wire_of(codec).compress(x, coding=coding, frame_id=5)
        assert all(m[4] == 2 for m in messages)
        assert torch.equal(wire_of(codec).decompress(messages), reference)
    assert torch.equal(wire_of(codec).decompress(wire_of(codec).compress(x)), reference)  # v1 still, with the new fingerprint
    path = tmp_path / "codec.safetensors"
    fingerprint = wire_of(codec).export_codebooks(str(path))
    receiver = ReVQomCodec(channels=32, reduction=4, codebook_size=16, num_stages=2)
    receiver.load_state_dict(codec.state_dict())  # state dicts carry no tables
    with pytest.raises(CodebookMismatchError):
        wire_of(receiver).decompress(wire_of(codec).compress(x, coding="entropy"))
    assert wire_of(receiver).import_codebooks(str(path)) == fingerprint
    assert wire_of(receiver).entropy_tables.equals(tables)
    assert torch.equal(wire_of(receiver).decompress(wire_of(codec).compress(x, coding="context")), reference)
    wire_of(codec).fit_entropy_tables(codec.quantizer.ema_counts)  # usage counts work too
    assert not wire_of(codec).entropy_tables.has_context
