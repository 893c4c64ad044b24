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
from dataclasses import dataclass

import numpy as np

from . import framing
from .bundle import FORMAT_VERSION_BUNDLE
from .codebook_set import resolve_codebooks
from .errors import UnsupportedVersionError
from .fingerprint import FINGERPRINT_BYTES
from .framing import CRC, DEFAULT_MAX_MESSAGE_BYTES, DEFAULT_MAX_SYMBOLS, MAGIC
from .message_v2 import FORMAT_VERSION_2, MessageV2, decode_message_v2, encode_message_v2
from .packing import bits_for_codebook_size, pack_indices, packed_size
from .shapes import StagedIndices, axis_length

FORMAT_VERSION = 1
_HEADER = struct.Struct("<4sBBBBHHH16sI")
HEADER_BYTES = _HEADER.size
OVERHEAD_BYTES = HEADER_BYTES + CRC.size
_U16_MAX = 0xFFFF


@dataclass(frozen=True, eq=False)
class Message(StagedIndices):
    """A decoded (or to-be-encoded) message.

    Attributes:
        codebook_size: K, a power of two in 2..65536.
        dim: channels of the codewords (C_r).
        fingerprint: 16-byte identity of the codebooks that made the indices.
        indices: [n_q, H, W] codes in ``[0, K)``; decoded ones are of
            :func:`~.packing.index_dtype` (uint8 for K <= 256, int16 up to 32768, else int32).
    """

    codebook_size: int
    dim: int
    fingerprint: bytes
    indices: np.ndarray

    height = axis_length("indices", 1, "H, rows of the map.")
    width = axis_length("indices", 2, "W, columns of the map.")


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
    return framing.with_crc(header + payload)


def decode_message(data: bytes, max_bytes: int = DEFAULT_MAX_MESSAGE_BYTES, codebooks: object | None = None,
                   max_symbols: int = DEFAULT_MAX_SYMBOLS) -> Message | MessageV2:
    """Parse and validate one message of format version 1 or 2.

    Every header field is checked (against the length, the limits and, when given, the
    codebooks) before the payload is unpacked, straight into the smallest index dtype,
    and any defect raises a :class:`MessageError` subclass; nothing else escapes.

    Args:
        data: the received bytes (bytes, bytearray or memoryview).
        max_bytes: messages longer than this are refused unread.
        codebooks: a :class:`~.codebook_set.CodebookSet` or a
            :class:`~.registry.CodebookRegistry`. When given, the fingerprint must be
            known (:class:`CodebookMismatchError`) and K, n_q, dim must match; version 2
            entropy-coded payloads cannot be decoded without it.
        max_symbols: limit on the declared number of symbols (n_q * H * W in version 1,
            ns * th * tw in version 2; :class:`MessageTooLargeError` above it).

    Returns:
        :class:`Message` for version 1, :class:`~.message_v2.MessageV2` for version 2.
    """
    data = framing.received_bytes(data, max_bytes)
    if len(data) > len(MAGIC) and data[len(MAGIC)] == FORMAT_VERSION_2:
        return decode_message_v2(data, max_bytes=max_bytes, codebooks=codebooks, max_symbols=max_symbols)
    framing.check_min_length(data, OVERHEAD_BYTES)
    _, version, flags, bits, num_stages, dim, height, width, fingerprint, payload_len = _HEADER.unpack_from(data)
    if version == FORMAT_VERSION_BUNDLE:
        raise UnsupportedVersionError("format version 3 is a tile bundle: read it with decode_bundle or a TileAssembler")
    if version != FORMAT_VERSION:
        raise UnsupportedVersionError(f"format version {version} is not supported (this decoder reads 1 and 2)")
    framing.check_length_and_crc(data, HEADER_BYTES, payload_len)
    if flags != 0:
        raise UnsupportedVersionError(f"flags {flags:#04x} are not supported in format version {FORMAT_VERSION}")
    framing.check_field_ranges(bits, {"n_q": num_stages, "dim": dim, "H": height, "W": width})
    count = num_stages * height * width
    framing.check_symbol_limit(count, max_symbols)
    framing.check_fixed_rate_length(payload_len, count, bits, f"n_q={num_stages} x {height} x {width}")
    if codebooks is not None:
        resolve_codebooks(codebooks, fingerprint, (1 << bits, num_stages, dim))
    indices = framing.unpack_payload(data, HEADER_BYTES, (num_stages, height, width), bits)
    return Message(codebook_size=1 << bits, dim=dim, fingerprint=fingerprint, indices=indices)
