"""Version 1 of the ReVQom message: fixed-rate code indices of one agent's BEV map.

Layout (little-endian; see docs/bitstream.md)::

    offset size field
         0    4 magic "RVQM"
         4    1 format version (1)
         5    1 flags (0 in version 1)
         6    1 log2(K), bits per index (1..16)
         7    1 n_q, stages (1..255)
         8    2 dim, codeword channels
        10    2 height H
        12    2 width W
        14   16 codebook fingerprint
        30    4 payload length in bytes = ceil(n_q * H * W * log2(K) / 8)
        34    P payload: indices in [stage, row, col] C order, MSB-first, zero-padded
      34+P    4 CRC-32 (zlib) of bytes [0, 34 + P)
"""

from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass

import numpy as np

from .codebook_set import resolve_codebooks
from .errors import (
    CorruptMessageError,
    InconsistentMessageError,
    MessageError,
    MessageTooLargeError,
    TruncatedMessageError,
    UnsupportedVersionError,
)
from .fingerprint import FINGERPRINT_BYTES
from .message_v2 import (
    DEFAULT_MAX_SYMBOLS,
    MessageV2,
    decode_message_v2,
    encode_message_v2,
)
from .packing import MAX_BITS, pack_indices, packed_size, unpack_indices

MAGIC = b"RVQM"
FORMAT_VERSION = 1
_HEADER = struct.Struct("<4sBBBBHHH16sI")
_CRC = struct.Struct("<I")
HEADER_BYTES = _HEADER.size
OVERHEAD_BYTES = HEADER_BYTES + _CRC.size
DEFAULT_MAX_MESSAGE_BYTES = 64 * 1024 * 1024
_U16_MAX = 0xFFFF


@dataclass(frozen=True, eq=False)
class Message:
    """A decoded (or to-be-encoded) message.

    Attributes:
        codebook_size: K, a power of two in 2..65536.
        dim: channels of the codewords (C_r).
        fingerprint: 16-byte identity of the codebooks that made the indices.
        indices: [n_q, H, W] int64 codes in ``[0, K)``.
    """

    codebook_size: int
    dim: int
    fingerprint: bytes
    indices: np.ndarray

    @property
    def num_stages(self) -> int:
        return int(self.indices.shape[0])

    @property
    def height(self) -> int:
        return int(self.indices.shape[1])

    @property
    def width(self) -> int:
        return int(self.indices.shape[2])

    @property
    def bits_per_index(self) -> int:
        return self.codebook_size.bit_length() - 1


def bits_for_codebook_size(codebook_size: int) -> int:
    """log2(K) for a power-of-two K in 2..65536, else ``ValueError``."""
    if codebook_size < 2 or codebook_size & (codebook_size - 1) or codebook_size > (1 << MAX_BITS):
        raise ValueError(f"codebook_size must be a power of two in 2..{1 << MAX_BITS}, got {codebook_size}")
    return codebook_size.bit_length() - 1


def message_size(num_stages: int, height: int, width: int, codebook_size: int) -> int:
    """Exact byte length of an encoded message."""
    return OVERHEAD_BYTES + packed_size(num_stages * height * width, bits_for_codebook_size(codebook_size))


def encode_message(message: Message, codebooks: object | None = None) -> bytes:
    """Serialize a :class:`Message` (version 1) or a :class:`~.message_v2.MessageV2`.

    ``codebooks`` (a :class:`~.codebook_set.CodebookSet` with tables) is needed only to
    entropy-code a version-2 message. Raises ``ValueError`` on fields the format cannot hold.
    """
    if not isinstance(message, Message):
        if isinstance(message, MessageV2):
            return encode_message_v2(message, codebooks)  # type: ignore[arg-type]
        raise TypeError(f"cannot encode {type(message).__name__}")
    bits = bits_for_codebook_size(message.codebook_size)
    indices = np.asarray(message.indices)
    if indices.ndim != 3:
        raise ValueError(f"indices must have shape [n_q, H, W], got {indices.shape}")
    num_stages, height, width = indices.shape
    if not 1 <= num_stages <= 0xFF:
        raise ValueError(f"n_q must be in 1..255, got {num_stages}")
    if not (1 <= height <= _U16_MAX and 1 <= width <= _U16_MAX):
        raise ValueError(f"H and W must be in 1..{_U16_MAX}, got {height} x {width}")
    if not 1 <= message.dim <= _U16_MAX:
        raise ValueError(f"dim must be in 1..{_U16_MAX}, got {message.dim}")
    if len(message.fingerprint) != FINGERPRINT_BYTES:
        raise ValueError(f"fingerprint must be {FINGERPRINT_BYTES} bytes, got {len(message.fingerprint)}")
    payload = pack_indices(indices, bits)
    header = _HEADER.pack(
        MAGIC, FORMAT_VERSION, 0, bits, num_stages, message.dim, height, width,
        bytes(message.fingerprint), len(payload),
    )
    body = header + payload
    return body + _CRC.pack(zlib.crc32(body))


def decode_message(
    data: bytes,
    max_bytes: int = DEFAULT_MAX_MESSAGE_BYTES,
    codebooks: object | None = None,
    max_symbols: int | None = None,
):
    """Parse and validate one message of format version 1 or 2.

    Every check runs before anything is allocated from declared sizes, and any defect
    raises a :class:`MessageError` subclass; nothing else escapes.

    Args:
        data: the received bytes (bytes, bytearray or memoryview).
        max_bytes: messages longer than this are refused unread.
        codebooks: a :class:`~.codebook_set.CodebookSet` or a
            :class:`~.registry.CodebookRegistry`. When given, the fingerprint must be
            known (:class:`CodebookMismatchError`) and K, n_q, dim must match; version 2
            entropy-coded payloads cannot be decoded without it.
        max_symbols: version 2 only: limit on the declared number of symbols
            (default :data:`~.message_v2.DEFAULT_MAX_SYMBOLS`).

    Returns:
        :class:`Message` for version 1, :class:`~.message_v2.MessageV2` for version 2.
    """
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise MessageError(f"a message must be bytes, got {type(data).__name__}")
    data = bytes(data)
    if len(data) > len(MAGIC) and data[: len(MAGIC)] == MAGIC and data[len(MAGIC)] == 2:
        limit = DEFAULT_MAX_SYMBOLS if max_symbols is None else max_symbols
        return decode_message_v2(data, max_bytes=max_bytes, codebooks=codebooks, max_symbols=limit)
    if len(data) >= len(MAGIC) and data[: len(MAGIC)] != MAGIC:
        raise CorruptMessageError("not a ReVQom message (bad magic)")
    if len(data) < OVERHEAD_BYTES:
        raise TruncatedMessageError(f"message of {len(data)} bytes is shorter than the {OVERHEAD_BYTES}-byte minimum")
    if len(data) > max_bytes:
        raise MessageTooLargeError(f"message of {len(data)} bytes exceeds the limit of {max_bytes} bytes")
    _, version, flags, bits, num_stages, dim, height, width, fingerprint, payload_len = _HEADER.unpack_from(data)
    if version != FORMAT_VERSION:
        raise UnsupportedVersionError(f"format version {version} is not supported (this decoder reads 1 and 2)")
    expected_len = OVERHEAD_BYTES + payload_len
    if len(data) < expected_len:
        raise TruncatedMessageError(f"message declares {expected_len} bytes but has {len(data)}")
    if len(data) > expected_len:
        raise CorruptMessageError(f"{len(data) - expected_len} unexpected bytes after the message")
    (crc,) = _CRC.unpack_from(data, expected_len - _CRC.size)
    if zlib.crc32(data[: expected_len - _CRC.size]) != crc:
        raise CorruptMessageError("CRC mismatch")
    if flags != 0:
        raise UnsupportedVersionError(f"flags {flags:#04x} are not supported in format version {FORMAT_VERSION}")
    if not 1 <= bits <= MAX_BITS:
        raise InconsistentMessageError(f"bits per index {bits} is outside 1..{MAX_BITS}")
    if num_stages == 0 or dim == 0 or height == 0 or width == 0:
        raise InconsistentMessageError(
            f"zero-sized field: n_q={num_stages}, dim={dim}, H={height}, W={width}"
        )
    count = num_stages * height * width
    if payload_len != packed_size(count, bits):
        raise InconsistentMessageError(
            f"payload of {payload_len} bytes does not match n_q={num_stages} x {height} x {width} at {bits} bits"
        )
    values, padding_clean = unpack_indices(data[HEADER_BYTES : HEADER_BYTES + payload_len], count, bits)
    if not padding_clean:
        raise CorruptMessageError("non-zero padding bits after the last index")
    if codebooks is not None:
        resolve_codebooks(codebooks, fingerprint, (1 << bits, num_stages, dim))
    return Message(
        codebook_size=1 << bits,
        dim=dim,
        fingerprint=fingerprint,
        indices=values.reshape(num_stages, height, width),
    )
