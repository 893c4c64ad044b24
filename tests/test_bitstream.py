"""Wire format v1: packing, header checks, and fuzzing of the decoder."""

import struct

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from support.byte_mutations import COMMON_KINDS, apply_common_mutation, refix_crc

from revqom_plugin.bitstream import (
    HEADER_BYTES,
    MAGIC,
    OVERHEAD_BYTES,
    CodebookMismatchError,
    CodebookSet,
    CorruptMessageError,
    InconsistentMessageError,
    Message,
    MessageError,
    MessageTooLargeError,
    TruncatedMessageError,
    UnsupportedVersionError,
    codebook_fingerprint,
    decode_message,
    encode_message,
    index_dtype,
    message_size,
    pack_indices,
    unpack_indices,
)

FINGERPRINT = bytes(range(16))


def make_message(k: int = 64, n_q: int = 3, h: int = 5, w: int = 7, seed: int = 0) -> bytes:
    indices = np.random.default_rng(seed).integers(0, k, size=(n_q, h, w))
    return encode_message(Message(k, 16, FINGERPRINT, indices))


def assert_rejected_or_canonical(data: bytes) -> None:
    """The decoder's contract: a MessageError, or a message that re-encodes to the same bytes."""
    try:
        message = decode_message(data)
    except MessageError:
        return
    assert encode_message(message) == bytes(data)


@pytest.mark.parametrize("bits", range(1, 17))
def test_pack_unpack_round_trip(bits: int) -> None:
    values = np.random.default_rng(bits).integers(0, 1 << bits, size=1001)
    packed = pack_indices(values, bits)
    assert len(packed) == (1001 * bits + 7) // 8
    restored, clean = unpack_indices(packed, 1001, bits)
    assert clean and np.array_equal(restored, values) and restored.dtype == index_dtype(1 << bits)


@pytest.mark.parametrize("bits", [1, 3, 12, 16])
def test_unpack_across_blocks_and_at_the_largest_code(bits: int) -> None:
    count = 8 * (1 << 16) * 2 + 5  # more than two blocks of 64 Ki groups, the last group cut short
    values = np.random.default_rng(bits).integers(0, 1 << bits, size=count)
    values[-1] = (1 << bits) - 1
    restored, clean = unpack_indices(memoryview(pack_indices(values, bits)), count, bits)
    assert clean and np.array_equal(restored, values)


def test_index_dtype_is_the_smallest_that_torch_reduces() -> None:
    sizes = (2, 256, 512, 32768, 65536)
    assert [index_dtype(k) for k in sizes] == [np.uint8, np.uint8, np.int16, np.int16, np.int32]


def test_pack_is_msb_first() -> None:
    assert pack_indices(np.array([1, 2, 3]), 2) == bytes([0b01101100])
    assert pack_indices(np.array([5]), 3) == bytes([0b10100000])


def test_pack_rejects_out_of_range_values() -> None:
    with pytest.raises(ValueError):
        pack_indices(np.array([4]), 2)
    with pytest.raises(ValueError):
        pack_indices(np.array([-1]), 2)


def test_message_layout_and_round_trip() -> None:
    indices = np.random.default_rng(1).integers(0, 64, size=(3, 128, 128))
    data = encode_message(Message(64, 16, FINGERPRINT, indices))
    assert len(data) == 36864 + OVERHEAD_BYTES == message_size(3, 128, 128, 64)
    assert data[:4] == MAGIC and data[4] == 1
    message = decode_message(data)
    assert (message.codebook_size, message.num_stages, message.dim) == (64, 3, 16)
    assert (message.height, message.width, message.fingerprint) == (128, 128, FINGERPRINT)
    assert np.array_equal(message.indices, indices) and message.indices.dtype == np.uint8  # smallest for K = 64


def test_specific_errors() -> None:
    data = bytearray(make_message())
    with pytest.raises(CorruptMessageError, match="magic"):
        decode_message(b"XXXX" + bytes(data[4:]))
    with pytest.raises(TruncatedMessageError):
        decode_message(bytes(data[:10]))
    with pytest.raises(TruncatedMessageError):
        decode_message(bytes(data[:-1]))
    with pytest.raises(CorruptMessageError, match="unexpected bytes"):
        decode_message(bytes(data) + b"\x00")
    flipped = bytearray(data)
    flipped[HEADER_BYTES + 3] ^= 0x10
    with pytest.raises(CorruptMessageError, match="CRC"):
        decode_message(bytes(flipped))
    version = bytearray(data)
    version[4] = 9
    with pytest.raises(UnsupportedVersionError):
        decode_message(refix_crc(version))
    flags = bytearray(data)
    flags[5] = 1
    with pytest.raises(UnsupportedVersionError, match="flags"):
        decode_message(refix_crc(flags))
    bits = bytearray(data)
    bits[6] = 5  # payload no longer matches 3 x 5 x 7 at 5 bits
    with pytest.raises(InconsistentMessageError):
        decode_message(refix_crc(bits))
    zero = bytearray(data)
    zero[10:12] = b"\x00\x00"
    with pytest.raises(InconsistentMessageError, match="zero-sized"):
        decode_message(refix_crc(zero))
    with pytest.raises(MessageTooLargeError):
        decode_message(bytes(data), max_bytes=len(data) - 1)
    with pytest.raises(MessageError):
        decode_message("not bytes")  # type: ignore[arg-type]


def test_message_errors_follow_the_package_error_convention() -> None:
    """A bad message is the user's problem (UserError: one line from the tools) and a ValueError."""
    from revqom_plugin.bitstream import BudgetExceededError, CodebookFileError
    from revqom_plugin.cli import run_tool
    from revqom_plugin.errors import UserError

    for error_type in (MessageError, CodebookFileError, BudgetExceededError):
        assert issubclass(error_type, UserError) and issubclass(error_type, ValueError)
    with pytest.raises(UserError):
        decode_message(b"XXXX" + make_message()[4:])

    def tool(argv: list[str]) -> int:
        decode_message(b"XXXX" + make_message()[4:])
        return 0

    assert run_tool("decode", tool, []) == 2


def test_huge_declared_sizes_are_refused_without_allocation() -> None:
    data = bytearray(make_message())
    data[10:14] = struct.pack("<HH", 0xFFFF, 0xFFFF)  # H = W = 65535
    data[30:34] = struct.pack("<I", 0xFFFFFFF0)
    with pytest.raises(TruncatedMessageError):
        decode_message(refix_crc(data))


def test_symbol_limit_and_receiver_codebooks_are_checked_before_unpacking() -> None:
    data = make_message(4, 1, 3, 3)  # 9 symbols
    with pytest.raises(MessageTooLargeError, match="9 symbols"):
        decode_message(data, max_symbols=8)
    assert decode_message(data, max_symbols=9).num_stages == 1
    bad_padding = bytearray(encode_message(Message(4, 16, FINGERPRINT, np.array([[[1, 2, 3]]]))))
    bad_padding[HEADER_BYTES] |= 0b01
    receiver = CodebookSet(np.zeros((1, 8, 16), dtype=np.float32))  # K = 8, the message has K = 4
    with pytest.raises(InconsistentMessageError, match="K, n_q, dim"):
        decode_message(refix_crc(bad_padding), codebooks=receiver)


def test_nonzero_padding_is_corruption() -> None:
    # 1 stage x 1 x 3 at 2 bits = 6 bits: 2 padding bits in the only payload byte.
    data = bytearray(encode_message(Message(4, 1, FINGERPRINT, np.array([[[1, 2, 3]]]))))
    data[HEADER_BYTES] |= 0b01
    with pytest.raises(CorruptMessageError, match="padding"):
        decode_message(refix_crc(data))


def test_encode_rejects_unrepresentable_messages() -> None:
    with pytest.raises(ValueError, match="power of two"):
        encode_message(Message(48, 16, FINGERPRINT, np.zeros((1, 2, 2), dtype=np.int64)))
    with pytest.raises(ValueError, match="fingerprint"):
        encode_message(Message(4, 16, b"short", np.zeros((1, 2, 2), dtype=np.int64)))
    with pytest.raises(ValueError, match="out of range"):
        encode_message(Message(4, 16, FINGERPRINT, np.full((1, 2, 2), 4)))
    with pytest.raises(ValueError, match="shape"):
        encode_message(Message(4, 16, FINGERPRINT, np.zeros((2, 2), dtype=np.int64)))


def test_fingerprint_sensitivity() -> None:
    codebooks = np.random.default_rng(0).standard_normal((3, 64, 16)).astype(np.float32)
    base = codebook_fingerprint(codebooks)
    assert len(base) == 16 and codebook_fingerprint(codebooks.copy()) == base
    changed = codebooks.copy()
    changed.view(np.uint32)[1, 5, 3] ^= 1  # one bit of one codeword
    assert codebook_fingerprint(changed) != base
    assert codebook_fingerprint(codebooks.reshape(3, 32, 32)) != base
    assert codebook_fingerprint(codebooks.reshape(6, 32, 16)) != base
    assert issubclass(CodebookMismatchError, MessageError) and issubclass(MessageError, ValueError)


VALID = [make_message(4, 1, 3, 3), make_message(64, 3, 5, 7), make_message(1024, 2, 4, 9), make_message(2, 4, 1, 1)]


def mutations(valid: list[bytes] = VALID) -> st.SearchStrategy[bytes]:
    """``valid`` messages with bit flips, truncations, insertions, overwrites, header edits."""
    base = st.sampled_from(valid)

    @st.composite
    def mutate(draw: st.DrawFn) -> bytes:
        data = bytearray(draw(base))
        for _ in range(draw(st.integers(1, 4))):
            data = apply_common_mutation(draw, data, draw(st.sampled_from(COMMON_KINDS)), HEADER_BYTES, 64)
        return bytes(data)

    return mutate()


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.binary(max_size=256))
def test_random_bytes_raise_only_message_error(data: bytes) -> None:
    assert_rejected_or_canonical(data)
    assert_rejected_or_canonical(MAGIC + data)
    assert_rejected_or_canonical(MAGIC + b"\x01" + data)


@settings(max_examples=500, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(mutations())
def test_mutated_messages_raise_only_message_error(data: bytes) -> None:
    assert_rejected_or_canonical(data)


@pytest.mark.slow
@settings(max_examples=10_000, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.one_of(mutations(), st.binary(max_size=512)))
def test_fuzz_decoder_10k_cases(data: bytes) -> None:
    assert_rejected_or_canonical(data)
