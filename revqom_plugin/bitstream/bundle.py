"""Tile bundles (format version 3): many tiles of one agent's frame in one datagram.

A version-2 tile packet carries 46 bytes of header and CRC around every tile: at 8 x 8
tiles that is a third of a fixed-rate tile and more than half of a context-coded one.
A bundle states the fields its tiles share once and each tile as a 7-byte record; its
payloads are exactly those of the version-2 tile packets it replaces (fixed-rate or
ANS, the same coders), so it holds the same codes in fewer bytes. A lost bundle loses
all its tiles: bundles trade loss granularity for header bytes.

Layout (little-endian; see docs/bitstream.md)::

    offset size field
         0    4 magic "RVQM"
         4    1 format version (3)
         5    1 log2(K)
         6    1 n_q of the codebooks
         7    2 dim
         9    2 H, 11 2 W       map size
        13    2 th, 15 2 tw     tile grid (edge tiles are clipped to the map)
        17    4 frame id
        21    2 agent id
        23    8 fingerprint (first 8 bytes)
        31    2 record count R (>= 1)
        33  7 R records, each: tile index (u16, row-major on the grid), flags (u8: bit 0
            entropy-coded, bit 1 context model, bit 3 context network), s0 (u8), ns (u8), payload length P (u16)
         .  sum P  the payloads, in record order, each as in a version-2 tile packet
         .    4 CRC-32 (zlib) of all bytes before it

:func:`bundle_packets` turns version-2 tile packets into bundles; :func:`decode_bundle`
parses one into its tiles (as :class:`~.message_v2.MessageV2`);
:class:`~.tiles.TileAssembler` accepts bundles and packets alike.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Sequence

from . import framing
from .codebook_set import FINGERPRINT_PREFIX_BYTES
from .errors import InconsistentMessageError, UnsupportedVersionError
from .framing import CRC, DEFAULT_MAX_MESSAGE_BYTES, DEFAULT_MAX_SYMBOLS, MAGIC
from .message_v2 import (
    _HEADER_TILE,
    FLAG_CONTEXT,
    FLAG_ENTROPY,
    FLAG_NETWORK,
    FLAG_TILED,
    FORMAT_VERSION_2,
    TILE_OVERHEAD_BYTES,
    HeaderFields,
    MessageV2,
    message_from_fields,
)

FORMAT_VERSION_BUNDLE = 3
_HEADER = struct.Struct(f"<4sBBBHHHHHIH{FINGERPRINT_PREFIX_BYTES}sH")
_RECORD = struct.Struct("<HBBBH")
BUNDLE_HEADER_BYTES = _HEADER.size  # 33
BUNDLE_OVERHEAD_BYTES = BUNDLE_HEADER_BYTES + CRC.size  # 37
RECORD_BYTES = _RECORD.size  # 7
#: bytes a tile costs in a bundle less than as its own version-2 packet
SAVED_BYTES_PER_TILE = TILE_OVERHEAD_BYTES - RECORD_BYTES  # 39
_RECORD_FLAGS = FLAG_ENTROPY | FLAG_CONTEXT | FLAG_NETWORK
_U16_MAX = 0xFFFF


def is_bundle(data: object) -> bool:
    """Whether ``data`` announces itself as a tile bundle (magic and version 3; nothing checked)."""
    return isinstance(data, (bytes, bytearray, memoryview)) and len(data) > 4 and \
        bytes(data[:4]) == MAGIC and data[4] == FORMAT_VERSION_BUNDLE


def peek_bundle_header(data: object) -> dict[str, int] | None:
    """Cheap look at a bundle's header (no CRC check, no records): for routing. None if not a bundle."""
    if not is_bundle(data) or len(data) < BUNDLE_OVERHEAD_BYTES:  # type: ignore[arg-type]
        return None
    fields = _HEADER.unpack_from(bytes(data[:BUNDLE_HEADER_BYTES]))  # type: ignore[index]
    return {"frame_id": fields[9], "agent_id": fields[10], "height": fields[4], "width": fields[5]}


def grid_shape(height: int, width: int, tile_height: int, tile_width: int) -> tuple[int, int]:
    """Tiles per column and per row of an H x W map on a th x tw grid."""
    return math.ceil(height / tile_height), math.ceil(width / tile_width)


def bundle_packets(packets: Sequence[bytes], tile_size: int | tuple[int, int], max_bytes: int) -> list[bytes]:
    """Version-2 tile packets of one agent's frame -> bundles of at most ``max_bytes`` each.

    The packets (as :func:`~.tiles.encode_tiles` makes them: one frame, agent, map and
    codebook set, tiles on the ``tile_size`` grid) go into the bundles in their order, a new
    bundle starting when the next record would not fit. Each bundle costs
    :data:`BUNDLE_OVERHEAD_BYTES` plus :data:`RECORD_BYTES` and the payload per tile.

    Raises:
        ValueError: the packets are not tiles of one frame on that grid, or one tile does
            not fit ``max_bytes`` even alone.
    """
    tile_h, tile_w = (tile_size, tile_size) if isinstance(tile_size, int) else tile_size
    if not (1 <= tile_h <= _U16_MAX and 1 <= tile_w <= _U16_MAX):
        raise ValueError(f"tile size must be in 1..{_U16_MAX}, got {tile_size}")
    bundles: list[bytes] = []
    shared: tuple[object, ...] | None = None
    records: list[bytes] = []
    payloads: list[bytes] = []
    used = BUNDLE_OVERHEAD_BYTES

    def close() -> None:
        header = _HEADER.pack(MAGIC, FORMAT_VERSION_BUNDLE, *shared[:5], tile_h, tile_w, *shared[5:], len(records))
        bundles.append(framing.with_crc(header + b"".join(records) + b"".join(payloads)))

    for data in packets:
        fields = _own_tile_packet(data)
        common = (fields.bits, fields.total_stages, fields.dim, fields.height, fields.width, fields.frame_id,
                  fields.agent_id, fields.fingerprint)
        shared = shared or common
        if common != shared:
            raise ValueError("the packets are not all of one frame, agent, map and codebook set")
        rows, cols = grid_shape(fields.height, fields.width, tile_h, tile_w)
        index = fields.row // tile_h * cols + fields.col // tile_w
        expected = (min(tile_h, fields.height - fields.row), min(tile_w, fields.width - fields.col))
        on_grid = fields.row % tile_h == 0 and fields.col % tile_w == 0 and \
            (fields.tile_height, fields.tile_width) == expected
        if not on_grid or rows * cols > _U16_MAX + 1:
            raise ValueError(f"tile at ({fields.row}, {fields.col}) of {fields.tile_height}x{fields.tile_width} "
                             f"is not on the {tile_h}x{tile_w} grid (or the grid has over {_U16_MAX + 1} tiles)")
        payload = data[_HEADER_TILE.size : _HEADER_TILE.size + fields.payload_len]
        record = _RECORD.pack(index, fields.flags & _RECORD_FLAGS, fields.stage_start, fields.stages, len(payload))
        if BUNDLE_OVERHEAD_BYTES + len(record) + len(payload) > max_bytes:
            raise ValueError(f"a tile of {len(record) + len(payload)} bytes does not fit a bundle of {max_bytes} bytes")
        if used + len(record) + len(payload) > max_bytes:
            close()
            records, payloads, used = [], [], BUNDLE_OVERHEAD_BYTES
        records.append(record)
        payloads.append(payload)
        used += len(record) + len(payload)
    if records:
        close()
    return bundles


def _own_tile_packet(data: bytes) -> HeaderFields:
    """The header of a version-2 tile packet this process made (trusted: sizes only checked)."""
    if len(data) < TILE_OVERHEAD_BYTES or bytes(data[:4]) != MAGIC or data[4] != FORMAT_VERSION_2 \
            or not data[5] & FLAG_TILED:
        raise ValueError("bundle_packets takes version-2 tile packets")
    fields = HeaderFields._make(_HEADER_TILE.unpack_from(data))
    if len(data) != _HEADER_TILE.size + fields.payload_len + CRC.size or fields.payload_len > _U16_MAX:
        raise ValueError("a tile packet's length does not match its header (or its payload exceeds 65535 bytes)")
    return fields


def decode_bundle(
    data: bytes,
    max_bytes: int = DEFAULT_MAX_MESSAGE_BYTES,
    codebooks: object | None = None,
    max_symbols: int = DEFAULT_MAX_SYMBOLS,
) -> list[MessageV2]:
    """Parse and validate one bundle: its tiles, in record order, as tiled version-2 messages.

    Args as :func:`~.message_v2.decode_message_v2`; ``max_symbols`` bounds the symbols of
    all records together. The length and CRC are checked before any record, every record's
    fields as a version-2 tile header's before its payload is decoded, and the payloads
    must fill the bundle exactly. Only :class:`MessageError` subclasses escape.
    """
    data = framing.received_bytes(data, max_bytes)
    framing.check_min_length(data, BUNDLE_OVERHEAD_BYTES)
    (_, version, bits, total, dim, height, width, tile_h, tile_w, frame_id, agent_id, fingerprint,
     count) = _HEADER.unpack_from(data)
    if version != FORMAT_VERSION_BUNDLE:
        raise UnsupportedVersionError(f"format version {version} is not a tile bundle (version 3)")
    framing.check_field_ranges(bits, {"n_q": total, "dim": dim, "H": height, "W": width, "th": tile_h,
                                      "tw": tile_w, "records": count})
    framing.check_min_length(data, BUNDLE_OVERHEAD_BYTES + count * RECORD_BYTES, f"{count}-record bundle")
    records = [_RECORD.unpack_from(data, BUNDLE_HEADER_BYTES + i * RECORD_BYTES) for i in range(count)]
    framing.check_length_and_crc(data, BUNDLE_HEADER_BYTES, count * RECORD_BYTES + sum(r[4] for r in records))
    rows, cols = grid_shape(height, width, tile_h, tile_w)
    offset, symbols, messages = BUNDLE_HEADER_BYTES + count * RECORD_BYTES, 0, []
    for index, flags, stage_start, stages, payload_len in records:
        if flags & ~_RECORD_FLAGS:
            raise UnsupportedVersionError(f"unknown record flags {flags:#04x}")
        if index >= rows * cols:
            raise InconsistentMessageError(f"tile {index} is beyond the {rows}x{cols} grid")
        row, col = index // cols * tile_h, index % cols * tile_w
        fields = HeaderFields(MAGIC, FORMAT_VERSION_2, flags | FLAG_TILED, bits, total, stage_start, stages, dim,
                              height, width, row, col, min(tile_h, height - row), min(tile_w, width - col),
                              frame_id, agent_id, fingerprint, payload_len)
        message = message_from_fields(data, offset, fields, codebooks, max_symbols - symbols)
        symbols += message.indices.size
        offset += payload_len
        messages.append(message)
    return messages
