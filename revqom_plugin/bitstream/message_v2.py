"""Version 2 of the ReVQom message: fixed-rate or entropy-coded, whole map or one tile.

Layout (little-endian; see docs/bitstream.md). ``F`` is 16 (whole map) or 8 (tile)::

    offset size field
         0    4 magic "RVQM"
         4    1 format version (2)
         5    1 flags: bit 0 entropy-coded, bit 1 context model (tables), bit 2 tiled,
                   bit 3 learned context model (network; with bit 0, never with bit 1,
                   only from stage 0)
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
from collections import namedtuple
from dataclasses import dataclass

import numpy as np

from . import framing
from .codebook_set import FINGERPRINT_PREFIX_BYTES, CodebookSet, resolve_codebooks
from .context_network import ContextNetwork
from .entropy import decode_indices, decode_indices_network, encode_indices, encode_indices_network
from .errors import EntropyTablesRequiredError, InconsistentMessageError, UnsupportedVersionError
from .fingerprint import FINGERPRINT_BYTES
from .framing import CRC, DEFAULT_MAX_MESSAGE_BYTES, DEFAULT_MAX_SYMBOLS, MAGIC
from .packing import bits_for_codebook_size, pack_indices
from .shapes import StagedIndices, axis_length

FORMAT_VERSION_2 = 2
FLAG_ENTROPY = 0x01
FLAG_CONTEXT = 0x02
FLAG_TILED = 0x04
FLAG_NETWORK = 0x08
KNOWN_FLAGS = FLAG_ENTROPY | FLAG_CONTEXT | FLAG_TILED | FLAG_NETWORK
_PREFIX = "<4sBBBBBBHHHHHHHIH"
_HEADER_FULL = struct.Struct(_PREFIX + f"{FINGERPRINT_BYTES}sI")
_HEADER_TILE = struct.Struct(_PREFIX + f"{FINGERPRINT_PREFIX_BYTES}sI")
HEADER_BYTES_V2 = _HEADER_FULL.size  # 50
TILE_HEADER_BYTES = _HEADER_TILE.size  # 42
OVERHEAD_BYTES_V2 = HEADER_BYTES_V2 + CRC.size  # 54
TILE_OVERHEAD_BYTES = TILE_HEADER_BYTES + CRC.size  # 46
_U16_MAX = 0xFFFF
_U32_MAX = 0xFFFFFFFF

#: The header fields in wire order (see the module docstring); a tile bundle's record
#: (:mod:`.bundle`) is checked and decoded as these fields too.
HeaderFields = namedtuple(
    "HeaderFields",
    "magic version flags bits total_stages stage_start stages dim height width row col "
    "tile_height tile_width frame_id agent_id fingerprint payload_len",
)


@dataclass(frozen=True, eq=False)
class MessageV2(StagedIndices):
    """A decoded (or to-be-encoded) version-2 message: stages ``stage_start..`` of one tile.

    Attributes:
        codebook_size: K.
        dim: codeword channels.
        fingerprint: 16 bytes (whole map) or the first 8 bytes (tile) of the codebook set's fingerprint.
        indices: [ns, th, tw] codes in ``[0, K)``; decoded ones are of
            :func:`~.packing.index_dtype` (uint8 for K <= 256, int16 up to 32768, else int32).
        total_stages: n_q of the codebooks.
        stage_start: first stage carried (0 for a prefix).
        height, width: size of the whole map.
        row, col: tile origin in the map.
        frame_id, agent_id: which frame of which agent.
        entropy_coded, context_model, tiled, network_model: the flags (``network_model``:
            the codebook set's learned context network codes the payload).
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
    network_model: bool = False

    tile_height = axis_length("indices", 1, "th, rows of the tile.")
    tile_width = axis_length("indices", 2, "tw, columns of the tile.")

    @property
    def version(self) -> int:
        return FORMAT_VERSION_2

    @property
    def stage_stop(self) -> int:
        return self.stage_start + self.num_stages

    @property
    def flags(self) -> int:
        return (
            (FLAG_ENTROPY if self.entropy_coded else 0)
            | (FLAG_CONTEXT if self.context_model else 0)
            | (FLAG_TILED if self.tiled else 0)
            | (FLAG_NETWORK if self.network_model else 0)
        )


def encode_message_v2(message: MessageV2, codebooks: CodebookSet | None = None) -> bytes:
    """Serialize a :class:`MessageV2`. Entropy coding needs ``codebooks`` with tables, or
    with a context network for ``network_model`` (stages from 0, at most the network's).

    Raises ``ValueError`` on fields the format cannot hold.
    """
    size = message.codebook_size
    bits = bits_for_codebook_size(size)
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
    if (message.context_model or message.network_model) and not message.entropy_coded:
        raise ValueError("the context model needs entropy coding")
    if message.context_model and message.network_model:
        raise ValueError("a message is coded with the context tables or the context network, not both")
    if indices.min() < 0 or indices.max() >= size:
        raise ValueError(f"indices out of range [0, {size})")
    if message.entropy_coded:
        if codebooks is None or (codebooks.network if message.network_model else codebooks.tables) is None:
            raise ValueError("entropy coding needs codebooks with entropy tables (or a context network)")
        if not codebooks.matches(fingerprint):
            raise ValueError("the message fingerprint is not the fingerprint of these codebooks")
        if (codebooks.codebook_size, codebooks.num_stages, codebooks.dim) != (size, total, message.dim):
            raise ValueError("K, n_q or dim differ from the codebooks")
        if message.network_model:
            _check_network_stages(codebooks.network, message.stage_start, stages, ValueError)  # type: ignore[arg-type]
            payload = encode_indices_network(indices, codebooks.network)  # type: ignore[arg-type]
        else:
            payload = encode_indices(indices, codebooks.tables, message.stage_start, message.context_model)  # type: ignore[arg-type]
    else:
        payload = pack_indices(indices, bits)
    return framing.with_crc(header.pack(
        MAGIC, FORMAT_VERSION_2, message.flags, bits, total, message.stage_start, stages, message.dim,
        height, width, message.row, message.col, tile_h, tile_w, message.frame_id, message.agent_id,
        fingerprint, len(payload),
    ) + payload)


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

    Only :class:`MessageError` subclasses escape. Every header field is checked against
    the length, the limits and the codebooks before the payload is decoded, so memory
    stays within the output (:func:`~.packing.index_dtype` per symbol) plus a few MiB.
    """
    data = framing.received_bytes(data, max_bytes)
    framing.check_min_length(data, TILE_OVERHEAD_BYTES)
    layout = _header_layout(data)
    framing.check_min_length(data, layout.size + CRC.size, "overhead")
    header = HeaderFields._make(layout.unpack_from(data))
    framing.check_length_and_crc(data, layout.size, header.payload_len)
    return message_from_fields(data, layout.size, header, codebooks, max_symbols)


def message_from_fields(
    data: bytes, offset: int, header: HeaderFields, codebooks: object | None, max_symbols: int
) -> MessageV2:
    """Check the header ``fields`` of one tile (or whole map) and decode its payload at
    ``data[offset:]`` (whose length and CRC the caller has checked): a version-2 message or
    one record of a tile bundle (:mod:`.bundle`). Only :class:`MessageError` subclasses escape."""
    _check_header(header, max_symbols)
    resolved: CodebookSet | None = None
    if codebooks is not None:
        resolved = resolve_codebooks(codebooks, header.fingerprint, (1 << header.bits, header.total_stages, header.dim))
    shape = (header.stages, header.tile_height, header.tile_width)
    if header.flags & FLAG_ENTROPY:
        values = _decode_entropy_payload(data, offset, header, shape, resolved)
    else:
        values = framing.unpack_payload(data, offset, shape, header.bits)
    return MessageV2(
        codebook_size=1 << header.bits, dim=header.dim, fingerprint=header.fingerprint, indices=values,
        total_stages=header.total_stages, stage_start=header.stage_start, height=header.height,
        width=header.width, row=header.row, col=header.col, frame_id=header.frame_id, agent_id=header.agent_id,
        entropy_coded=bool(header.flags & FLAG_ENTROPY), context_model=bool(header.flags & FLAG_CONTEXT),
        tiled=bool(header.flags & FLAG_TILED), network_model=bool(header.flags & FLAG_NETWORK),
    )


def _header_layout(data: bytes) -> struct.Struct:
    """The header layout (whole map or tile) of a message whose version is 2 and flags known."""
    version, flags = data[4], data[5]
    if version != FORMAT_VERSION_2:
        raise UnsupportedVersionError(f"format version {version} is not version 2")
    if flags & ~KNOWN_FLAGS:
        raise UnsupportedVersionError(f"unknown flags {flags:#04x}")
    return _HEADER_TILE if flags & FLAG_TILED else _HEADER_FULL


def _check_header(header: HeaderFields, max_symbols: int) -> None:
    """Field ranges, stage range, tile geometry, the symbol limit and the payload length."""
    entropy, context, tiled, network = (
        bool(header.flags & flag) for flag in (FLAG_ENTROPY, FLAG_CONTEXT, FLAG_TILED, FLAG_NETWORK)
    )
    if (context or network) and not entropy:
        raise InconsistentMessageError("context-model flag without the entropy-coded flag")
    if context and network:
        raise InconsistentMessageError("both context-model flags (tables and network) are set")
    if network and header.stage_start != 0:
        raise InconsistentMessageError(f"a network-coded message starts at stage 0, not {header.stage_start}")
    framing.check_field_ranges(header.bits, {
        "n_q": header.total_stages, "ns": header.stages, "dim": header.dim, "H": header.height,
        "W": header.width, "th": header.tile_height, "tw": header.tile_width,
    })
    stage_stop = header.stage_start + header.stages
    if stage_stop > header.total_stages:
        raise InconsistentMessageError(
            f"stages {header.stage_start}..{stage_stop - 1} exceed n_q = {header.total_stages}"
        )
    tile_h, tile_w = header.tile_height, header.tile_width
    if header.row + tile_h > header.height or header.col + tile_w > header.width:
        raise InconsistentMessageError(
            f"tile {tile_h}x{tile_w} at ({header.row}, {header.col}) leaves the {header.height}x{header.width} map"
        )
    if not tiled and (header.row, header.col, tile_h, tile_w) != (0, 0, header.height, header.width):
        raise InconsistentMessageError("a message that is not tiled must cover the whole map")
    count = header.stages * tile_h * tile_w
    framing.check_symbol_limit(count, max_symbols)
    if not entropy:
        shape = f"{header.stages} x {tile_h} x {tile_w}"
        framing.check_fixed_rate_length(header.payload_len, count, header.bits, shape)
    elif header.payload_len % 4:
        raise InconsistentMessageError(f"entropy-coded payload of {header.payload_len} bytes is not whole 32-bit words")


def _decode_entropy_payload(
    data: bytes, offset: int, header: HeaderFields, shape: tuple[int, int, int], codebooks: CodebookSet | None
) -> np.ndarray:
    """``shape`` [ns, th, tw] indices of the ANS payload at ``data[offset:]``, with the sender's tables."""
    if codebooks is None:
        raise EntropyTablesRequiredError("an entropy-coded message needs the sender's codebooks and tables")
    payload = memoryview(data)[offset : offset + header.payload_len]
    if header.flags & FLAG_NETWORK:
        if codebooks.network is None:
            raise InconsistentMessageError("the message needs a context network these codebooks lack")
        _check_network_stages(codebooks.network, header.stage_start, header.stages, InconsistentMessageError)
        return decode_indices_network(payload, codebooks.network, *shape)
    context = bool(header.flags & FLAG_CONTEXT)
    tables = codebooks.tables
    if tables is None or (context and not tables.has_context):
        raise InconsistentMessageError("the message needs entropy tables (or a context model) these codebooks lack")
    return decode_indices(payload, tables, header.stage_start, *shape, context)


def _check_network_stages(network: ContextNetwork, stage_start: int, stages: int, error: type[Exception]) -> None:
    """Raise ``error`` unless stages ``stage_start..+stages`` are a prefix the network codes."""
    if stage_start != 0 or not 1 <= stages <= network.num_stages:
        raise error(f"the context network codes stage prefixes 0..k-1 with k <= {network.num_stages}, "
                    f"not stages {stage_start}..{stage_start + stages - 1}")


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
