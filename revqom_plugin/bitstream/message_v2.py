"""Version 2 of the ReVQom message: fixed-rate or entropy-coded, whole map or one tile.

Layout (little-endian; see docs/bitstream.md). ``F`` is 16 (whole map) or 8 (tile)::

    offset size field
         0    4 magic "RVQM"
         4    1 format version (2)
         5    1 flags: bit 0 entropy-coded, bit 1 context model, bit 2 tiled
         6    1 log2(K)
         7    1 n_q of the codebooks
         8    1 first stage s0 carried
         9    1 stages carried ns (s0 + ns <= n_q)
        10    2 dim
        12    2 H, 14 2 W          map size
        16    2 y0, 18 2 x0        tile origin (0, 0 for a whole map)
        20    2 th, 22 2 tw        tile size (H, W for a whole map)
        24    4 frame id
        28    2 agent id
        30    F fingerprint (tile: its first 8 bytes)
      30+F    4 payload length P
      34+F    P payload
    34+F+P    4 CRC-32 (zlib) of all bytes before it
"""

from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass

import numpy as np

from .codebook_set import FINGERPRINT_PREFIX_BYTES, CodebookSet, resolve_codebooks
from .entropy import decode_indices, encode_indices
from .errors import (
    CorruptMessageError,
    EntropyTablesRequiredError,
    InconsistentMessageError,
    MessageError,
    MessageTooLargeError,
    TruncatedMessageError,
    UnsupportedVersionError,
)
from .fingerprint import FINGERPRINT_BYTES
from .packing import MAX_BITS, pack_indices, packed_size, unpack_indices

MAGIC = b"RVQM"
FORMAT_VERSION_2 = 2
FLAG_ENTROPY = 0x01
FLAG_CONTEXT = 0x02
FLAG_TILED = 0x04
KNOWN_FLAGS = FLAG_ENTROPY | FLAG_CONTEXT | FLAG_TILED
_PREFIX = "<4sBBBBBBHHHHHHHIH"
_HEADER_FULL = struct.Struct(_PREFIX + f"{FINGERPRINT_BYTES}sI")
_HEADER_TILE = struct.Struct(_PREFIX + f"{FINGERPRINT_PREFIX_BYTES}sI")
_CRC = struct.Struct("<I")
HEADER_BYTES_V2 = _HEADER_FULL.size  # 50
TILE_HEADER_BYTES = _HEADER_TILE.size  # 42
OVERHEAD_BYTES_V2 = HEADER_BYTES_V2 + _CRC.size  # 54
TILE_OVERHEAD_BYTES = TILE_HEADER_BYTES + _CRC.size  # 46
DEFAULT_MAX_MESSAGE_BYTES = 64 * 1024 * 1024
#: Decoders refuse messages declaring more symbols (ns * th * tw) than this: an
#: entropy-coded payload of a few bytes can legitimately stand for millions of
#: background symbols, so the declared size cannot be bounded by the length alone.
DEFAULT_MAX_SYMBOLS = 1 << 22
_U16_MAX = 0xFFFF
_U32_MAX = 0xFFFFFFFF


@dataclass(frozen=True, eq=False)
class MessageV2:
    """A decoded (or to-be-encoded) version-2 message: stages ``stage_start..`` of one tile.

    Attributes:
        codebook_size: K.
        dim: codeword channels.
        fingerprint: 16 bytes (whole map) or the first 8 bytes (tile) of the codebook set's fingerprint.
        indices: [ns, th, tw] int64 codes.
        total_stages: n_q of the codebooks.
        stage_start: first stage carried (0 for a prefix).
        height, width: size of the whole map.
        row, col: tile origin in the map.
        frame_id, agent_id: which frame of which agent.
        entropy_coded, context_model, tiled: the flags.
    """

    codebook_size: int
    dim: int
    fingerprint: bytes
    indices: np.ndarray
    total_stages: int
    stage_start: int = 0
    height: int = 0
    width: int = 0
    row: int = 0
    col: int = 0
    frame_id: int = 0
    agent_id: int = 0
    entropy_coded: bool = False
    context_model: bool = False
    tiled: bool = False

    @property
    def version(self) -> int:
        return FORMAT_VERSION_2

    @property
    def num_stages(self) -> int:
        """Stages carried by this message (``ns``)."""
        return int(self.indices.shape[0])

    @property
    def stage_stop(self) -> int:
        return self.stage_start + self.num_stages

    @property
    def tile_height(self) -> int:
        return int(self.indices.shape[1])

    @property
    def tile_width(self) -> int:
        return int(self.indices.shape[2])

    @property
    def bits_per_index(self) -> int:
        return self.codebook_size.bit_length() - 1

    @property
    def flags(self) -> int:
        return (
            (FLAG_ENTROPY if self.entropy_coded else 0)
            | (FLAG_CONTEXT if self.context_model else 0)
            | (FLAG_TILED if self.tiled else 0)
        )


def encode_message_v2(message: MessageV2, codebooks: CodebookSet | None = None) -> bytes:
    """Serialize a :class:`MessageV2`. Entropy coding needs ``codebooks`` with tables.

    Raises ``ValueError`` on fields the format cannot hold.
    """
    size = message.codebook_size
    if size < 2 or size & (size - 1) or size > (1 << MAX_BITS):
        raise ValueError(f"codebook_size must be a power of two in 2..{1 << MAX_BITS}, got {size}")
    bits = size.bit_length() - 1
    indices = np.asarray(message.indices)
    if indices.ndim != 3 or 0 in indices.shape:
        raise ValueError(f"indices must have shape [ns, th, tw] with no zero size, got {indices.shape}")
    stages, tile_h, tile_w = indices.shape
    total = message.total_stages
    if not (1 <= total <= 0xFF and 0 <= message.stage_start and message.stage_start + stages <= total):
        raise ValueError(f"stages {message.stage_start}..+{stages} do not fit n_q = {total} (1..255)")
    height = message.height or tile_h
    width = message.width or tile_w
    if not (1 <= height <= _U16_MAX and 1 <= width <= _U16_MAX and 1 <= message.dim <= _U16_MAX):
        raise ValueError(f"H, W and dim must be in 1..{_U16_MAX}")
    if not (0 <= message.row and message.row + tile_h <= height and 0 <= message.col and message.col + tile_w <= width):
        raise ValueError(f"tile {tile_h}x{tile_w} at ({message.row}, {message.col}) leaves the {height}x{width} map")
    if not message.tiled and (message.row, message.col, tile_h, tile_w) != (0, 0, height, width):
        raise ValueError("a message that is not tiled must cover the whole map")
    if not (0 <= message.frame_id <= _U32_MAX and 0 <= message.agent_id <= _U16_MAX):
        raise ValueError("frame_id must fit uint32 and agent_id uint16")
    fingerprint = bytes(message.fingerprint)
    header = _HEADER_TILE if message.tiled else _HEADER_FULL
    expected_fp = FINGERPRINT_PREFIX_BYTES if message.tiled else FINGERPRINT_BYTES
    if len(fingerprint) != expected_fp:
        raise ValueError(f"fingerprint must be {expected_fp} bytes here, got {len(fingerprint)}")
    if message.context_model and not message.entropy_coded:
        raise ValueError("the context model needs entropy coding")
    if indices.min() < 0 or indices.max() >= size:
        raise ValueError(f"indices out of range [0, {size})")
    if message.entropy_coded:
        if codebooks is None or codebooks.tables is None:
            raise ValueError("entropy coding needs codebooks with entropy tables")
        if not codebooks.matches(fingerprint):
            raise ValueError("the message fingerprint is not the fingerprint of these codebooks")
        if (codebooks.codebook_size, codebooks.num_stages, codebooks.dim) != (size, total, message.dim):
            raise ValueError("K, n_q or dim differ from the codebooks")
        payload = encode_indices(indices, codebooks.tables, message.stage_start, message.context_model)
    else:
        payload = pack_indices(indices, bits)
    body = header.pack(
        MAGIC, FORMAT_VERSION_2, message.flags, bits, total, message.stage_start, stages, message.dim,
        height, width, message.row, message.col, tile_h, tile_w, message.frame_id, message.agent_id,
        fingerprint, len(payload),
    ) + payload
    return body + _CRC.pack(zlib.crc32(body))


def decode_message_v2(
    data: bytes,
    max_bytes: int = DEFAULT_MAX_MESSAGE_BYTES,
    codebooks: object | None = None,
    max_symbols: int = DEFAULT_MAX_SYMBOLS,
) -> MessageV2:
    """Parse and validate one version-2 message.

    Args:
        data: the received bytes.
        max_bytes: longer messages are refused unread.
        codebooks: a :class:`CodebookSet`, or anything with ``resolve(fingerprint) ->
            CodebookSet`` (a :class:`~.registry.CodebookRegistry`). Needed for
            entropy-coded payloads; when given, the fingerprint must match
            (:class:`CodebookMismatchError`) and so must K, n_q and dim.
        max_symbols: refuse messages declaring more than ``ns * th * tw`` symbols.

    Only :class:`MessageError` subclasses escape; nothing is allocated from declared
    sizes before they are checked against the length and the limits.
    """
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise MessageError(f"a message must be bytes, got {type(data).__name__}")
    data = bytes(data)
    if len(data) >= len(MAGIC) and data[: len(MAGIC)] != MAGIC:
        raise CorruptMessageError("not a ReVQom message (bad magic)")
    if len(data) < TILE_OVERHEAD_BYTES:
        raise TruncatedMessageError(f"message of {len(data)} bytes is shorter than the {TILE_OVERHEAD_BYTES}-byte minimum")
    if len(data) > max_bytes:
        raise MessageTooLargeError(f"message of {len(data)} bytes exceeds the limit of {max_bytes} bytes")
    version, flags = data[4], data[5]
    if version != FORMAT_VERSION_2:
        raise UnsupportedVersionError(f"format version {version} is not version 2")
    if flags & ~KNOWN_FLAGS:
        raise UnsupportedVersionError(f"unknown flags {flags:#04x}")
    tiled = bool(flags & FLAG_TILED)
    header = _HEADER_TILE if tiled else _HEADER_FULL
    overhead = header.size + _CRC.size
    if len(data) < overhead:
        raise TruncatedMessageError(f"message of {len(data)} bytes is shorter than its {overhead}-byte overhead")
    (_, _, _, bits, total, stage_start, stages, dim, height, width, row, col, tile_h, tile_w,
     frame_id, agent_id, fingerprint, payload_len) = header.unpack_from(data)
    expected_len = overhead + payload_len
    if len(data) < expected_len:
        raise TruncatedMessageError(f"message declares {expected_len} bytes but has {len(data)}")
    if len(data) > expected_len:
        raise CorruptMessageError(f"{len(data) - expected_len} unexpected bytes after the message")
    (crc,) = _CRC.unpack_from(data, expected_len - _CRC.size)
    if zlib.crc32(data[: expected_len - _CRC.size]) != crc:
        raise CorruptMessageError("CRC mismatch")
    entropy = bool(flags & FLAG_ENTROPY)
    context = bool(flags & FLAG_CONTEXT)
    if context and not entropy:
        raise InconsistentMessageError("context-model flag without the entropy-coded flag")
    if not 1 <= bits <= MAX_BITS:
        raise InconsistentMessageError(f"bits per index {bits} is outside 1..{MAX_BITS}")
    if 0 in (total, stages, dim, height, width, tile_h, tile_w):
        raise InconsistentMessageError(
            f"zero-sized field: n_q={total}, ns={stages}, dim={dim}, H={height}, W={width}, tile={tile_h}x{tile_w}"
        )
    if stage_start + stages > total:
        raise InconsistentMessageError(f"stages {stage_start}..{stage_start + stages - 1} exceed n_q = {total}")
    if row + tile_h > height or col + tile_w > width:
        raise InconsistentMessageError(f"tile {tile_h}x{tile_w} at ({row}, {col}) leaves the {height}x{width} map")
    if not tiled and (row, col, tile_h, tile_w) != (0, 0, height, width):
        raise InconsistentMessageError("a message that is not tiled must cover the whole map")
    count = stages * tile_h * tile_w
    if count > max_symbols:
        raise MessageTooLargeError(f"message declares {count} symbols, more than the limit of {max_symbols}")
    payload = data[header.size : header.size + payload_len]
    if not entropy and payload_len != packed_size(count, bits):
        raise InconsistentMessageError(
            f"payload of {payload_len} bytes does not match {stages} x {tile_h} x {tile_w} at {bits} bits"
        )
    if entropy and payload_len % 4:
        raise InconsistentMessageError(f"entropy-coded payload of {payload_len} bytes is not whole 32-bit words")
    resolved: CodebookSet | None = None
    if codebooks is not None:
        resolved = resolve_codebooks(codebooks, fingerprint, (1 << bits, total, dim))
    if entropy:
        if resolved is None:
            raise EntropyTablesRequiredError("an entropy-coded message needs the sender's codebooks and tables")
        tables = resolved.tables
        if tables is None or (context and not tables.has_context):
            raise InconsistentMessageError("the message needs entropy tables (or a context model) these codebooks lack")
        values = decode_indices(payload, tables, stage_start, stages, tile_h, tile_w, context)
    else:
        flat, padding_clean = unpack_indices(payload, count, bits)
        if not padding_clean:
            raise CorruptMessageError("non-zero padding bits after the last index")
        values = flat.reshape(stages, tile_h, tile_w)
    return MessageV2(
        codebook_size=1 << bits, dim=dim, fingerprint=fingerprint, indices=values, total_stages=total,
        stage_start=stage_start, height=height, width=width, row=row, col=col, frame_id=frame_id,
        agent_id=agent_id, entropy_coded=entropy, context_model=context, tiled=tiled,
    )


def peek_header(data: bytes) -> dict[str, int] | None:
    """Cheap look at a v2 header (no CRC check, no payload): for routing packets. None if not v2."""
    if not isinstance(data, (bytes, bytearray, memoryview)) or len(data) < TILE_OVERHEAD_BYTES:
        return None
    data = bytes(data[:HEADER_BYTES_V2])
    if data[:4] != MAGIC or data[4] != FORMAT_VERSION_2 or data[5] & ~KNOWN_FLAGS:
        return None
    header = _HEADER_TILE if data[5] & FLAG_TILED else _HEADER_FULL
    if len(data) < header.size:
        return None
    fields = header.unpack_from(data)
    return {"frame_id": fields[14], "agent_id": fields[15], "height": fields[8], "width": fields[9]}
