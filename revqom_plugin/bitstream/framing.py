"""Checks shared by the version-1 and version-2 decoders: framing, CRC, declared sizes.

Each check raises a :class:`~.errors.MessageError` subclass naming the problem, and none
allocates anything from a declared size: the decoders call them, in this order, before
they unpack a payload.
"""

from __future__ import annotations

import math
import struct
import zlib

import numpy as np

from .errors import (
    CorruptMessageError,
    InconsistentMessageError,
    MessageError,
    MessageTooLargeError,
    TruncatedMessageError,
)
from .packing import MAX_BITS, packed_size, unpack_indices

MAGIC = b"RVQM"
CRC = struct.Struct("<I")
DEFAULT_MAX_MESSAGE_BYTES = 64 * 1024 * 1024
#: Decoders refuse messages declaring more symbols than this (n_q * H * W in version 1,
#: ns * th * tw in version 2): an entropy-coded payload of a few bytes can legitimately
#: stand for millions of background symbols, so the declared size cannot be bounded by
#: the length alone.
DEFAULT_MAX_SYMBOLS = 1 << 22


def with_crc(body: bytes) -> bytes:
    """``body`` followed by its CRC-32 (zlib, little-endian): a complete message."""
    return body + CRC.pack(zlib.crc32(body))


def received_bytes(data: object, max_bytes: int) -> bytes:
    """``data`` as bytes once it is bytes-like, at most ``max_bytes`` long (checked
    before anything is copied) and, if 4 bytes or longer, starts with the magic."""
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise MessageError(f"a message must be bytes, got {type(data).__name__}")
    size = memoryview(data).nbytes
    if size > max_bytes:
        raise MessageTooLargeError(f"message of {size} bytes exceeds the limit of {max_bytes} bytes")
    data = bytes(data)
    if len(data) >= len(MAGIC) and data[: len(MAGIC)] != MAGIC:
        raise CorruptMessageError("not a ReVQom message (bad magic)")
    return data


def check_min_length(data: bytes, minimum: int, what: str = "minimum") -> None:
    """:class:`TruncatedMessageError` if ``data`` is shorter than ``minimum`` bytes."""
    if len(data) < minimum:
        raise TruncatedMessageError(f"message of {len(data)} bytes is shorter than the {minimum}-byte {what}")


def check_length_and_crc(data: bytes, header_bytes: int, payload_len: int) -> None:
    """The message is exactly header + payload + CRC bytes long and its CRC-32 matches."""
    expected_len = header_bytes + payload_len + CRC.size
    if len(data) < expected_len:
        raise TruncatedMessageError(f"message declares {expected_len} bytes but has {len(data)}")
    if len(data) > expected_len:
        raise CorruptMessageError(f"{len(data) - expected_len} unexpected bytes after the message")
    (crc,) = CRC.unpack_from(data, expected_len - CRC.size)
    if zlib.crc32(memoryview(data)[: expected_len - CRC.size]) != crc:
        raise CorruptMessageError("CRC mismatch")


def check_field_ranges(bits: int, sizes: dict[str, int]) -> None:
    """``bits`` per index in 1..16 and no zero among ``sizes`` (field name -> value)."""
    if not 1 <= bits <= MAX_BITS:
        raise InconsistentMessageError(f"bits per index {bits} is outside 1..{MAX_BITS}")
    if 0 in sizes.values():
        named = ", ".join(f"{name}={value}" for name, value in sizes.items())
        raise InconsistentMessageError(f"zero-sized field: {named}")


def check_symbol_limit(count: int, max_symbols: int) -> None:
    """:class:`MessageTooLargeError` if the message declares more than ``max_symbols`` symbols."""
    if count > max_symbols:
        raise MessageTooLargeError(f"message declares {count} symbols, more than the limit of {max_symbols}")


def check_fixed_rate_length(payload_len: int, count: int, bits: int, shape: str) -> None:
    """A fixed-rate payload is exactly ``ceil(count * bits / 8)`` bytes (``shape`` names the count)."""
    if payload_len != packed_size(count, bits):
        raise InconsistentMessageError(f"payload of {payload_len} bytes does not match {shape} at {bits} bits")


def unpack_payload(data: bytes, offset: int, shape: tuple[int, ...], bits: int) -> np.ndarray:
    """The fixed-rate indices at ``data[offset:]`` (length already checked) as ``shape``,
    of :func:`~.packing.index_dtype` (uint8 for K <= 256); non-zero padding bits raise
    :class:`CorruptMessageError`."""
    count = math.prod(shape)
    payload = memoryview(data)[offset : offset + packed_size(count, bits)]
    values, padding_clean = unpack_indices(payload, count, bits)
    if not padding_clean:
        raise CorruptMessageError("non-zero padding bits after the last index")
    return values.reshape(shape)
