"""Sender and receiver of version-2 messages: stage prefixes, byte budgets, tiles, assembly.

Sender:

* :func:`encode_frame` - one whole-map message with the largest stage prefix that fits
  ``max_bytes``;
* :func:`encode_tiles` - independently decodable packets, one per spatial tile (or per
  tile and stage group), each with its own header and CRC, so a lost packet costs only
  its pixels; under a budget, either stage 0 of every tile first, then stage 1, and so
  on (``fill="stages"``), or whole tiles one after another (``fill="tiles"``), in both
  the most important tiles first (the most foreground codes, or the sender's own
  per-pixel ``priority``); with ``bundle_bytes`` the same tiles travel as tile bundles
  (:mod:`.bundle`: one header for many tiles).

Receiver: :class:`TileAssembler` (or :func:`assemble_tiles`) takes whatever arrived, in
any order, and returns an :class:`Assembly`: indices [n_q, H, W] (-1 where missing), the
number of stages received at each pixel, and the validity mask [H, W] (stage 0 arrived).
Bundles are taken apart into their tiles. Bad, foreign, duplicate or overlapping packets
are counted and ignored; nothing raises.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

from .bundle import BUNDLE_OVERHEAD_BYTES, SAVED_BYTES_PER_TILE, bundle_packets, decode_bundle, is_bundle
from .codebook_set import FINGERPRINT_PREFIX_BYTES, CodebookSet
from .errors import BudgetExceededError, MessageError
from .framing import DEFAULT_MAX_MESSAGE_BYTES, DEFAULT_MAX_SYMBOLS
from .message_v2 import OVERHEAD_BYTES_V2, TILE_OVERHEAD_BYTES, MessageV2, decode_message_v2, encode_message_v2

CODINGS = ("fixed", "entropy", "context", "network", "auto")
#: how :func:`encode_tiles` fills a byte budget: stage by stage over every tile, tile by tile, or
#: the largest whole-map stage prefix in one message (the stages fill when not even stage 0 fits)
FILLS = ("stages", "tiles", "map")
#: (entropy_coded, context_model, network_model) of each coding but ``auto``
_FLAGS = {"fixed": (False, False, False), "entropy": (True, False, False), "context": (True, True, False),
          "network": (True, False, True)}


def _codings(coding: str, codebooks: CodebookSet, stage_start: int, stages: int) -> list[str]:
    """The codings ``coding`` stands for with these codebooks, for a packet of ``stages``
    stages from ``stage_start``.

    ``auto`` is every coding the codebooks allow: fixed; entropy with tables; context with
    a tabled context model; network with a context network, for prefixes (from stage 0)
    of at most the network's stages.
    """
    tables = codebooks.tables
    if coding == "entropy" and tables is None:
        raise ValueError("coding='entropy' needs codebooks with entropy tables")
    if coding == "context" and (tables is None or not tables.has_context):
        raise ValueError("coding='context' needs entropy tables with a context model")
    if coding == "network" and codebooks.network is None:
        raise ValueError("coding='network' needs codebooks with a context network")
    if coding == "network" and stage_start:
        raise ValueError(f"coding='network' codes stage prefixes from stage 0, this packet starts at stage "
                         f"{stage_start} (use whole prefixes: stages_per_packet=None)")
    if coding in _FLAGS:
        return [coding]
    if coding != "auto":
        raise ValueError(f"coding must be one of {CODINGS}, got {coding!r}")
    candidates = ["fixed"]
    if tables is not None:
        candidates += ["entropy", "context"] if tables.has_context else ["entropy"]
    if codebooks.network is not None and stage_start == 0 and stages <= codebooks.network.num_stages:
        candidates.append("network")
    return candidates


def encode_packet(
    indices: np.ndarray,
    codebooks: CodebookSet,
    *,
    coding: str = "auto",
    stage_start: int = 0,
    height: int | None = None,
    width: int | None = None,
    row: int = 0,
    col: int = 0,
    tiled: bool = False,
    frame_id: int = 0,
    agent_id: int = 0,
) -> bytes:
    """One version-2 message for indices [ns, th, tw] of stages ``stage_start..``.

    ``coding``: ``"fixed"`` (bit-packed), ``"entropy"`` (order-0 ANS), ``"context"``
    (ANS with the tables' context model), ``"network"`` (ANS with the learned context
    network; stage prefixes from stage 0 only) or ``"auto"`` (the smallest of those the
    codebooks allow).
    """
    indices = np.asarray(indices)
    if indices.ndim != 3 or 0 in indices.shape:
        raise ValueError(f"indices must have shape [ns, th, tw] with no zero size, got {indices.shape}")
    if indices.dtype.kind not in "ui" or indices.min() < 0 or indices.max() >= codebooks.codebook_size:
        raise ValueError(f"indices must be integers, none out of range [0, {codebooks.codebook_size})")
    fingerprint = codebooks.fingerprint[:FINGERPRINT_PREFIX_BYTES] if tiled else codebooks.fingerprint

    def encode(coding_name: str) -> bytes:
        entropy, context, network = _FLAGS[coding_name]
        message = MessageV2(
            codebook_size=codebooks.codebook_size, dim=codebooks.dim, fingerprint=fingerprint,
            indices=indices, total_stages=codebooks.num_stages, stage_start=stage_start,
            height=height or indices.shape[1], width=width or indices.shape[2], row=row, col=col,
            frame_id=frame_id, agent_id=agent_id, entropy_coded=entropy, context_model=context,
            tiled=tiled, network_model=network,
        )
        return encode_message_v2(message, codebooks)

    candidates = _codings(coding, codebooks, stage_start, indices.shape[0])
    encoded: list[bytes] = []
    if "network" in candidates and len(candidates) > 1:
        # the network's estimate costs as much as its encoding: encode it, and let its
        # real size stand as its estimate among the tables' codings
        encoded.append(encode("network"))
        candidates = [c for c in candidates if c != "network"]
    if len(candidates) > 1 or encoded:
        overhead = TILE_OVERHEAD_BYTES if tiled else OVERHEAD_BYTES_V2
        known = 8 * (len(encoded[0]) - overhead) if encoded else None
        candidates = _likely_smallest(indices, codebooks, stage_start, candidates, known)
    encoded += [encode(c) for c in candidates]
    return min(encoded, key=len)


def _likely_smallest(indices: np.ndarray, codebooks: CodebookSet, stage_start: int, candidates: list[str],
                     known_bits: int | None = None) -> list[str]:
    """The candidates that may give the smallest payload, from ideal code lengths.

    An ANS payload is within ~1 % + 2 words of the ideal code length (and never below it
    by more than the coder's 64-bit initial state), so a coding whose estimate exceeds the
    best estimate (or ``known_bits``, an already encoded payload's size) by more than 2 %
    + 128 bits cannot win and is not encoded. With ``"auto"`` this costs one table lookup
    per symbol and coding instead of one encode.
    """
    tables = codebooks.tables
    if "context" in candidates and "entropy" in candidates:
        stages = tables.context_keys[:, 0]  # type: ignore[union-attr]
        if not np.any((stages >= stage_start) & (stages < stage_start + indices.shape[0])):
            # no context row for these stages: the context model is order-0, same bytes
            candidates = [c for c in candidates if c != "context"]
    estimates = []
    for coding in candidates:
        if coding == "fixed":
            bits = float(indices.size * (codebooks.codebook_size.bit_length() - 1))
        else:
            bits = tables.code_length_bits(indices, stage_start, coding == "context")  # type: ignore[union-attr]
        estimates.append(bits)
    best = min(estimates + ([] if known_bits is None else [float(known_bits)]))
    return [c for c, bits in zip(candidates, estimates) if bits <= best * 1.02 + 128]


def _check_indices(indices: np.ndarray, codebooks: CodebookSet, num_stages: int | None) -> tuple[np.ndarray, int]:
    if hasattr(indices, "detach"):
        indices = indices.detach().cpu().numpy()  # type: ignore[union-attr]
    indices = np.asarray(indices)
    if indices.ndim != 3 or 0 in indices.shape:
        raise ValueError(f"indices must have shape [n_q, H, W], got {indices.shape}")
    available = min(indices.shape[0], codebooks.num_stages)
    stages = available if num_stages is None else int(num_stages)
    if not 1 <= stages <= available:
        raise ValueError(f"num_stages must be in 1..{available}, got {num_stages}")
    return indices, stages


def encode_frame(
    indices: np.ndarray,
    codebooks: CodebookSet,
    *,
    coding: str = "auto",
    num_stages: int | None = None,
    max_bytes: int | None = None,
    frame_id: int = 0,
    agent_id: int = 0,
) -> bytes:
    """One whole-map message for indices [n_q, H, W]: stages ``0..k-1``.

    ``k`` is ``num_stages`` (default: all), or, with ``max_bytes``, the largest prefix up
    to it whose message (header and CRC included) fits.

    Raises:
        BudgetExceededError: not even stage 0 alone fits ``max_bytes``.
    """
    indices, stages = _check_indices(indices, codebooks, num_stages)
    for count in range(stages, 0, -1):
        data = encode_packet(indices[:count], codebooks, coding=coding, frame_id=frame_id, agent_id=agent_id)
        if max_bytes is None or len(data) <= max_bytes:
            return data
    raise BudgetExceededError(f"one stage needs {len(data)} bytes, more than the budget of {max_bytes}")


def tile_grid(height: int, width: int, tile_size: int | tuple[int, int]) -> list[tuple[int, int, int, int]]:
    """(row, col, tile_h, tile_w) of the tiles of an H x W map, row-major; edge tiles are smaller."""
    tile_h, tile_w = (tile_size, tile_size) if isinstance(tile_size, int) else tile_size
    if tile_h < 1 or tile_w < 1:
        raise ValueError(f"tile size must be >= 1, got {tile_size}")
    return [
        (r, c, min(tile_h, height - r), min(tile_w, width - c))
        for r in range(0, height, tile_h)
        for c in range(0, width, tile_w)
    ]


def _priority(indices: np.ndarray, tiles: list[tuple[int, int, int, int]], codebooks: CodebookSet,
              priority: np.ndarray | None) -> list[int]:
    """Tile order for a budget: the largest sum of ``priority`` [H, W] first, or without it the
    most pixels whose stage-0 code is not the background code; ties in tile order."""
    if priority is None:
        if codebooks.tables is not None:
            background = int(codebooks.tables.freqs[0].argmax())
        else:
            background = int(np.bincount(indices[0].ravel(), minlength=codebooks.codebook_size).argmax())
        priority = indices[0] != background
    else:
        priority = np.asarray(priority)
        if priority.shape != indices.shape[1:] or priority.dtype.kind not in "biuf" or \
                not np.isfinite(priority).all() or (priority < 0).any():
            raise ValueError(f"priority must be finite, non-negative numbers of shape {indices.shape[1:]}, "
                             f"got {priority.dtype} {priority.shape}")
    content = [float(priority[r : r + h, c : c + w].sum()) for r, c, h, w in tiles]
    return sorted(range(len(tiles)), key=lambda t: (-content[t], t))


def encode_tiles(
    indices: np.ndarray,
    codebooks: CodebookSet,
    *,
    tile_size: int | tuple[int, int] = 32,
    coding: str = "auto",
    num_stages: int | None = None,
    stages_per_packet: int | None = None,
    max_bytes: int | None = None,
    fill: str = "stages",
    priority: np.ndarray | None = None,
    frame_id: int = 0,
    agent_id: int = 0,
    bundle_bytes: int | None = None,
) -> list[bytes]:
    """Tiled packets for indices [n_q, H, W], each independently decodable.

    Args:
        tile_size: tile height and width (an int for square tiles).
        coding: as in :func:`encode_packet`, chosen per packet with ``"auto"``.
        num_stages: stages ``0..num_stages-1`` (default all).
        stages_per_packet: None: one packet per tile with all its stages; g: one packet
            per tile and group of g consecutive stages (a lost packet then costs only
            those stages; the context model's ``prev`` does not cross packets).
        max_bytes: total budget of the frame's packets (headers and CRCs included).
            Packets are added in the most important tiles first, each only if it fits
            and its tile's lower stages are in. The result may be empty.
        fill: with ``max_bytes``, ``"stages"`` adds stage 0 of every tile before any
            stage 1 (a coarse whole map first); ``"tiles"`` gives each tile in turn as
            many stages as fit (the most important places at full depth first);
            ``"map"`` sends one whole-map message (not tiled: one header, one coder
            stream, the context models see the whole map) with the largest stage prefix
            that fits (:func:`encode_frame`), and only when not even stage 0 of the map
            fits, tiles as ``"stages"`` does. A lost whole-map message loses the map.
        priority: with ``max_bytes``, the sender's importance of each pixel [H, W]
            (finite, >= 0; a tile's is its pixels' sum); None: the count of stage-0 codes
            other than the background code (the tables' most frequent, else this map's).
        bundle_bytes: None: one version-2 packet per tile (and stage group); else the same
            tiles as tile bundles (:mod:`.bundle`, version 3) of at most this many bytes
            each, one header for many tiles. ``max_bytes`` then counts the bundles' bytes.

    Returns:
        The packets (or bundles), in tile order (row-major), then stage order; with
        ``fill="map"`` the one whole-map message when it fits.
    """
    indices, stages = _check_indices(indices, codebooks, num_stages)
    if fill not in FILLS:
        raise ValueError(f"fill must be one of {FILLS}, got {fill!r}")
    if max_bytes is not None and fill == "map":
        try:
            return [encode_frame(indices, codebooks, coding=coding, num_stages=stages, max_bytes=max_bytes,
                                 frame_id=frame_id, agent_id=agent_id)]
        except BudgetExceededError:
            fill = "stages"  # not even the map's stage 0 fits: stage 0 of the most important tiles first
    height, width = indices.shape[1:]
    tiles = tile_grid(height, width, tile_size)

    @lru_cache(maxsize=None)  # the bundle fill may ask for a tile's packet more than once
    def packet(tile: int, start: int, stop: int) -> bytes:
        r, c, h, w = tiles[tile]
        return encode_packet(
            indices[start:stop, r : r + h, c : c + w], codebooks, coding=coding, stage_start=start,
            height=height, width=width, row=r, col=c, tiled=True, frame_id=frame_id, agent_id=agent_id,
        )

    if stages_per_packet is not None and stages_per_packet < 1:
        raise ValueError(f"stages_per_packet must be >= 1, got {stages_per_packet}")
    group = stages if stages_per_packet is None else stages_per_packet
    groups = [(s, min(stages, s + group)) for s in range(0, stages, group)]
    if bundle_bytes is not None and bundle_bytes < 1:
        raise ValueError(f"bundle_bytes must be >= 1 (or None for one packet per tile), got {bundle_bytes}")
    if max_bytes is None:
        packets = [packet(t, s, e) for t in range(len(tiles)) for s, e in groups]
        return packets if bundle_bytes is None else bundle_packets(packets, tile_size, bundle_bytes)
    order = _priority(indices, tiles, codebooks, priority)

    def fill_budget(budget: int, size: Callable[[bytes], int] = len) -> list[bytes]:
        if fill == "tiles":
            return _fill_budget_tile_by_tile(packet, order, groups, budget, stages_per_packet is None, size)
        if stages_per_packet is None:
            return _fill_budget_with_prefixes(packet, order, stages, budget, size)
        return _fill_budget_with_groups(packet, order, groups, budget, size)

    if bundle_bytes is None:
        return fill_budget(max_bytes)
    return _fill_budget_in_bundles(fill_budget, tile_size, max_bytes, bundle_bytes)


def _fill_budget_in_bundles(fill_budget: Callable[[int, Callable[[bytes], int]], list[bytes]],
                            tile_size: int | tuple[int, int], max_bytes: int, bundle_bytes: int) -> list[bytes]:
    """The budget filled with tiles as bundle records (each packet's size less
    SAVED_BYTES_PER_TILE), with room kept for the bundles' headers: one bundle's first, more
    while the chosen tiles need more bundles than that (fewer tiles each time, so it ends)."""
    reserved = 1
    while True:
        chosen = fill_budget(max_bytes - reserved * BUNDLE_OVERHEAD_BYTES, lambda data: len(data) - SAVED_BYTES_PER_TILE)
        bundles = bundle_packets(chosen, tile_size, bundle_bytes)
        if len(bundles) <= reserved:
            return bundles
        reserved = len(bundles)


def _fill_budget_tile_by_tile(
    packet: Callable[[int, int, int], bytes], order: list[int], groups: list[tuple[int, int]], max_bytes: int,
    prefixes: bool, size: Callable[[bytes], int] = len
) -> list[bytes]:
    """Tile by tile in ``order``, as deep as fits ``max_bytes``: with ``prefixes`` (one packet
    per tile, ``groups`` the one group of all stages) the largest stage prefix of the tile
    that fits, else the tile's stage ``groups`` while they fit; in tile, then stage order.
    A packet costs ``size(packet)`` bytes (here and in the other fills)."""
    chosen: dict[tuple[int, int], bytes] = {}
    used = 0
    for t in order:
        if prefixes:
            for count in range(groups[0][1], 0, -1):
                data = packet(t, 0, count)
                if used + size(data) <= max_bytes:
                    chosen[(t, 0)] = data
                    used += size(data)
                    break
            continue
        for g, (start, stop) in enumerate(groups):
            data = packet(t, start, stop)
            if used + size(data) > max_bytes:
                break
            chosen[(t, g)] = data
            used += size(data)
    return [chosen[key] for key in sorted(chosen)]


def _fill_budget_with_prefixes(
    packet: Callable[[int, int, int], bytes], order: list[int], stages: int, max_bytes: int,
    size: Callable[[bytes], int] = len
) -> list[bytes]:
    """One packet per tile (stages ``0..level-1``), levels raised stage by stage in tile
    ``order`` while the total stays within ``max_bytes``; in tile order."""
    sizes: dict[tuple[int, int], bytes] = {}
    level = [0] * len(order)
    used = 0
    for count in range(1, stages + 1):
        for t in order:
            if level[t] != count - 1:
                continue
            data = sizes.setdefault((t, count), packet(t, 0, count))
            delta = size(data) - (size(sizes[(t, count - 1)]) if count > 1 else 0)
            if used + delta <= max_bytes:
                level[t] = count
                used += delta
    return [sizes[(t, level[t])] for t in range(len(order)) if level[t]]


def _fill_budget_with_groups(
    packet: Callable[[int, int, int], bytes], order: list[int], groups: list[tuple[int, int]], max_bytes: int,
    size: Callable[[bytes], int] = len
) -> list[bytes]:
    """Packets of stage ``groups``, group by group in tile ``order``, each only if it fits
    ``max_bytes`` and its tile's previous group is in; in tile, then stage order."""
    chosen: dict[tuple[int, int], bytes] = {}
    used = 0
    for g, (start, stop) in enumerate(groups):
        for t in order:
            if g and (t, g - 1) not in chosen:
                continue
            data = packet(t, start, stop)
            if used + size(data) <= max_bytes:
                chosen[(t, g)] = data
                used += size(data)
    return [chosen[key] for key in sorted(chosen)]


# ------------------------------------------------------------------------ receiver
@dataclass
class Assembly:
    """What arrived of one agent's frame.

    Attributes:
        indices: [n_q, H, W] int64 codes, -1 where not received.
        stage_counts: [H, W] number of consecutive stages from stage 0 received per pixel.
        valid: [H, W] bool, ``stage_counts > 0`` (use the pixel).
        codebooks: the codebook set of the packets (None when a registry was given and
            no packet was accepted).
        frame_id, agent_id: of the accepted packets (None if none).
        accepted: tiles used (a version-2 packet is one tile, a bundle one per record).
        accepted_packets: packets (or bundles) of which a tile was used.
        duplicates: packets identical to data already received (ignored).
        rejected: one reason per refused packet (decode errors, foreign frame, overlap).
        received_bytes: bytes of the packets (or bundles) of which a tile was used.
    """

    indices: np.ndarray
    stage_counts: np.ndarray
    valid: np.ndarray
    codebooks: CodebookSet | None = None
    frame_id: int | None = None
    agent_id: int | None = None
    accepted: int = 0
    duplicates: int = 0
    rejected: list[str] = field(default_factory=list)
    received_bytes: int = 0
    accepted_packets: int = 0

    @property
    def valid_fraction(self) -> float:
        return float(self.valid.mean()) if self.valid.size else 0.0

    def prefix_indices(self) -> np.ndarray:
        """[n_q, H, W] with every entry beyond a pixel's stage count set to -1."""
        stages = np.arange(self.indices.shape[0])[:, None, None]
        return np.where(stages < self.stage_counts[None], self.indices, -1)

    def decode_sum(self) -> np.ndarray:
        """[dim, H, W] sum of the received prefix of codewords (zeros where invalid)."""
        if self.codebooks is None:
            raise ValueError("no packet was accepted, so the codebooks are unknown")
        return self.codebooks.decode_sum(self.indices, self.stage_counts)


class TileAssembler:
    """Collects the packets of one agent's frame and assembles them.

    Args:
        codebooks: a :class:`CodebookSet` or a registry (``resolve(fingerprint)``).
        height, width: the receiver's BEV grid; packets for another size are refused.
        frame_id, agent_id: accept only these (default: those of the first accepted packet).
        max_bytes, max_symbols: limits passed to the decoder (``max_symbols`` at most
            n_q * H * W: no packet of this map holds more).
    """

    def __init__(
        self,
        codebooks: object,
        height: int,
        width: int,
        *,
        frame_id: int | None = None,
        agent_id: int | None = None,
        max_bytes: int = DEFAULT_MAX_MESSAGE_BYTES,
        max_symbols: int = DEFAULT_MAX_SYMBOLS,
    ) -> None:
        if not (1 <= height <= 0xFFFF and 1 <= width <= 0xFFFF):
            raise ValueError(f"height and width must be in 1..65535, got {height} x {width}")
        self.source = codebooks
        self.height, self.width = int(height), int(width)
        self.frame_id, self.agent_id = frame_id, agent_id
        self.max_bytes, self.max_symbols = max_bytes, max_symbols
        self.codebooks: CodebookSet | None = codebooks if isinstance(codebooks, CodebookSet) else None
        self._indices: np.ndarray | None = None
        self._have: np.ndarray | None = None
        self.accepted = 0
        self.accepted_packets = 0
        self.duplicates = 0
        self.rejected: list[str] = []
        self.received_bytes = 0

    def add(self, data: bytes) -> bool:
        """Offer one packet (a version-2 tile packet or a tile bundle); True if indices of it
        were used. Never raises for bad data. A bundle counts one accepted packet per tile."""
        limits = dict(max_bytes=self.max_bytes, codebooks=self.codebooks or self.source,
                      max_symbols=self._symbol_limit())
        try:
            messages = decode_bundle(data, **limits) if is_bundle(data) else [decode_message_v2(data, **limits)]
        except MessageError as error:
            self.rejected.append(f"{type(error).__name__}: {error}")
            return False
        used = [self._place(message) for message in messages]
        if any(used):
            self.received_bytes += len(data)
            self.accepted_packets += 1
        return any(used)

    def _place(self, message: MessageV2) -> bool:
        """Put one decoded tile into the map; False (counted) if foreign, duplicate or overlapping."""
        if (message.height, message.width) != (self.height, self.width):
            self.rejected.append(f"map {message.height}x{message.width} is not {self.height}x{self.width}")
            return False
        if self.frame_id is not None and message.frame_id != self.frame_id:
            self.rejected.append(f"frame {message.frame_id} is not frame {self.frame_id}")
            return False
        if self.agent_id is not None and message.agent_id != self.agent_id:
            self.rejected.append(f"agent {message.agent_id} is not agent {self.agent_id}")
            return False
        if self.codebooks is None:
            self.codebooks = self.source.resolve(message.fingerprint)  # type: ignore[attr-defined]
        if self._indices is None:
            stages = self.codebooks.num_stages
            self._indices = np.full((stages, self.height, self.width), -1, dtype=np.int64)
            self._have = np.zeros((stages, self.height, self.width), dtype=bool)
        region = (
            slice(message.stage_start, message.stage_stop),
            slice(message.row, message.row + message.tile_height),
            slice(message.col, message.col + message.tile_width),
        )
        have = self._have[region]  # type: ignore[index]
        if have.any():
            if have.all() and np.array_equal(self._indices[region], message.indices):
                self.duplicates += 1
            else:
                self.rejected.append("overlaps data already received")
            return False
        self._indices[region] = message.indices
        self._have[region] = True  # type: ignore[index]
        self.frame_id, self.agent_id = message.frame_id, message.agent_id
        self.accepted += 1
        return True

    def _symbol_limit(self) -> int:
        """``max_symbols``, lowered to what a packet of this map can hold: n_q * H * W
        (n_q <= 255 until the codebooks are known), so a forged packet costs at most
        the decode of one whole frame."""
        stages = self.codebooks.num_stages if self.codebooks is not None else 0xFF
        return min(self.max_symbols, stages * self.height * self.width)

    def result(self) -> Assembly:
        stages = self.codebooks.num_stages if self.codebooks is not None else 0
        if self._indices is None:
            indices = np.full((stages, self.height, self.width), -1, dtype=np.int64)
            counts = np.zeros((self.height, self.width), dtype=np.int64)
        else:
            indices = self._indices.copy()
            running = np.ones((self.height, self.width), dtype=bool)
            counts = np.zeros((self.height, self.width), dtype=np.int64)
            for stage in range(stages):
                running &= self._have[stage]  # type: ignore[index]
                counts += running
        return Assembly(
            indices=indices, stage_counts=counts, valid=counts > 0,
            codebooks=self.codebooks,
            frame_id=self.frame_id if self.accepted else None,
            agent_id=self.agent_id if self.accepted else None,
            accepted=self.accepted, duplicates=self.duplicates, rejected=list(self.rejected),
            received_bytes=self.received_bytes, accepted_packets=self.accepted_packets,
        )


def assemble_tiles(
    packets: Iterable[bytes],
    codebooks: object,
    height: int,
    width: int,
    **options: object,
) -> Assembly:
    """Assemble whatever packets arrived (any order, any subset, any garbage)."""
    assembler = TileAssembler(codebooks, height, width, **options)  # type: ignore[arg-type]
    for data in packets:
        assembler.add(data)
    return assembler.result()
