"""A frame's feature maps over a simulated link: stage prefix, entropy coding, byte budget,
tile loss.

Every agent of a frame encodes its map; the ego's own map never crosses the link (it is
decoded locally, or kept raw with ``keep_own``), every collaborator's codes are
serialized as the :class:`Link` says, lost packets are dropped, and the receiver parses
what arrived and decodes it, with the pixels of lost (or, under a budget, unsent) tiles
taking the ego's features (:func:`~.resilience.fallback_invalid`). :func:`transmit`
returns what the receiver holds and what the link carried (:class:`Transmission`).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass

import numpy as np
import torch

from ..bitstream.bundle import BUNDLE_OVERHEAD_BYTES
from ..bitstream.tiles import CODINGS, FILLS
from ..errors import UsageError
from .resilience import fallback_invalid
from .wire import CodecWire


#: the tile orders :class:`Link` offers under a byte budget
PRIORITIES = ("codes", "features")


@dataclass(frozen=True)
class Link:
    """What collaborators' messages go through (the ego's own map is never sent).

    Attributes:
        coding: None for version-1 fixed-rate messages (all stages, the default); else a
            version-2 coding, ``fixed``, ``entropy``, ``context``, ``network`` or ``auto``
            (``entropy`` and ``context`` need entropy tables on the wire, ``network`` the
            wire's context network; ``auto`` uses what the wire has).
        num_stages: stage prefix each collaborator sends (None: all n_q; version 2).
        tile_loss: probability that each tile packet of a collaborator is lost, in [0, 1);
            0 sends one whole-map message per agent, > 0 one packet per tile (version 2).
        tile_size: tile edge in feature-map pixels when tiled (``tile_loss > 0`` or
            ``max_bytes``).
        seed: loss pattern seed; frame ``f`` draws from ``default_rng([seed, f])``.
        max_bytes: each collaborator's budget per frame in bytes (every packet, headers
            and CRCs included), sent as tile packets (version 2); None: no budget.
        fill: how the budget is spent (``"stages"``, ``"tiles"`` or ``"map"``: the largest
            whole-map stage prefix in one message, tiles only when not even stage 0 fits;
            see :func:`~revqom_plugin.bitstream.encode_tiles`).
        priority: which tiles go first under the budget: ``"codes"``, those with the most
            stage-0 codes other than the background code; ``"features"``, those whose
            features differ most from the map's typical pixel (:func:`feature_content`).
        bundle_bytes: when tiled, None sends one version-2 packet per tile; else the tiles
            travel in tile bundles (version 3, one header for many tiles) of at most this
            many bytes, and a lost bundle loses all its tiles (``tile_loss`` is per bundle).
    """

    coding: str | None = None
    num_stages: int | None = None
    tile_loss: float = 0.0
    tile_size: int = 8
    seed: int = 0
    max_bytes: int | None = None
    fill: str = "stages"
    priority: str = "codes"
    bundle_bytes: int | None = None

    def __post_init__(self) -> None:
        if self.coding is not None and self.coding not in CODINGS:
            raise UsageError(f"coding must be None (version 1) or one of {CODINGS}, got {self.coding!r}")
        if self.num_stages is not None and self.num_stages < 1:
            raise UsageError(f"num_stages must be >= 1 (or None for all), got {self.num_stages}")
        if not 0.0 <= self.tile_loss < 1.0:
            raise UsageError(f"tile_loss must be in [0, 1), got {self.tile_loss}")
        if self.tile_size < 1:
            raise UsageError(f"tile_size must be >= 1, got {self.tile_size}")
        if self.seed < 0:
            raise UsageError(f"seed must be >= 0, got {self.seed}")
        if self.max_bytes is not None and self.max_bytes < 1:
            raise UsageError(f"max_bytes must be >= 1 (or None for no budget), got {self.max_bytes}")
        if self.fill not in FILLS:
            raise UsageError(f"fill must be one of {FILLS}, got {self.fill!r}")
        if self.priority not in PRIORITIES:
            raise UsageError(f"priority must be one of {PRIORITIES}, got {self.priority!r}")
        if self.bundle_bytes is not None and not self.tiled:
            raise UsageError("bundle_bytes needs tiles (tile_loss > 0 or max_bytes)")
        if self.bundle_bytes is not None and self.bundle_bytes <= BUNDLE_OVERHEAD_BYTES:
            raise UsageError(f"bundle_bytes must exceed a bundle's {BUNDLE_OVERHEAD_BYTES}-byte overhead, "
                             f"got {self.bundle_bytes}")

    @property
    def tiled(self) -> bool:
        """Whether collaborators send one packet per tile (tile loss or a byte budget)."""
        return self.tile_loss > 0 or self.max_bytes is not None

    @property
    def version(self) -> int:
        """Message format version used on this link (3: tile bundles)."""
        if self.bundle_bytes is not None:
            return 3
        return 1 if self.coding is None and self.num_stages is None and not self.tiled else 2

    def to_dict(self) -> dict[str, object]:
        return asdict(self)


#: the plain link: version-1 fixed-rate messages, nothing lost
PLAIN_LINK = Link()


def feature_content(features: torch.Tensor) -> torch.Tensor:
    """How far each pixel's feature vector lies from its map's typical pixel: [N, C, H, W]
    -> [N, H, W], the L2 distance to the per-channel median over the map's pixels (large
    on structure and objects, near 0 on empty ground a map mostly holds)."""
    if features.dim() != 4:
        raise ValueError(f"features must be [N, C, H, W], got {tuple(features.shape)}")
    flat = features.flatten(2).float()
    typical = flat.median(dim=2, keepdim=True).values
    return (flat - typical).norm(dim=1).reshape(features.shape[0], *features.shape[2:])


@dataclass
class Transmission:
    """What one frame's transmission gave.

    Attributes:
        features: [N, C, H, W] what the receivers hold: each ego row its own map (decoded,
            or the input itself with ``keep_own``), every other row as received.
        indices: [N, n_q, H, W] every map's codes, all stages, as encoded.
        senders: rows that were sent (all rows not in ``ego_rows``).
        sent_bytes: per sender row, the bytes sent (all its packets, before loss).
        stages_sent: stages each sender sent.
        packets_sent, packets_lost: of the senders.
        encode_seconds: every map encoded plus the senders' serialization.
        decode_seconds: parsing the senders' bytes, decoding, loss fallback.
        valid: [N, H, W] bool, the pixels that arrived (ego rows all True); None
            when not tiled (no tile loss, no budget).
    """

    features: torch.Tensor
    indices: torch.Tensor
    senders: list[int]
    sent_bytes: dict[int, int]
    stages_sent: int
    packets_sent: int = 0
    packets_lost: int = 0
    encode_seconds: float = 0.0
    decode_seconds: float = 0.0
    valid: torch.Tensor | None = None


def sample_egos(num_rows: int, ego_rows: Sequence[int]) -> list[int]:
    """For each of ``num_rows`` stacked maps, the ego row of its sample (the last ego row at
    or before it): OpenCOOD stacks each sample's agents ego first."""
    egos = sorted(int(r) for r in ego_rows)
    if not egos or egos[0] != 0 or egos[-1] >= num_rows:
        raise ValueError(f"ego rows {list(ego_rows)} do not fit a batch of {num_rows} maps (row 0 must be an ego)")
    owner, current = [], 0
    for row in range(num_rows):
        if row in egos:
            current = row
        owner.append(current)
    return owner


@torch.no_grad()
def transmit(wire: CodecWire, features: torch.Tensor, link: Link = PLAIN_LINK, *, ego_rows: Sequence[int] = (0,),
             frame_id: int = 0, keep_own: bool = False) -> Transmission:
    """Encode every map of ``features`` [N, C, H, W], send the non-ego rows over ``link``,
    decode what arrived.

    Args:
        wire: the codec's wire front end (its entropy tables serve version-2 codings).
        ego_rows: the rows that are a sample's ego (OpenCOOD stacks samples ego first).
        frame_id: carried by version-2 messages; with ``seed`` it fixes the loss pattern.
        keep_own: each ego keeps its own raw features instead of their reconstruction.

    Raises:
        ValueError: ``link.num_stages`` exceeds the codec's n_q, or bad ``ego_rows``.
    """
    codec = wire.codec
    n_q = codec.quantizer.num_stages
    stages = n_q if link.num_stages is None else link.num_stages
    if stages > n_q:
        raise UsageError(f"link.num_stages = {link.num_stages} exceeds the codec's n_q = {n_q}")
    owner = sample_egos(features.shape[0], ego_rows)
    senders = [row for row, ego in enumerate(owner) if row != ego]
    start = time.perf_counter()
    indices = codec.encode(features)
    priority = feature_content(features[senders]) if link.max_bytes is not None and link.priority == "features" \
        and senders else None
    packets = _serialize(wire, indices, senders, link, frame_id, priority)
    encoded = time.perf_counter()
    kept = _drop_lost(packets, link, frame_id)
    restored, valid = _receive(wire, indices, senders, kept, link)
    if valid is not None:
        restored = fallback_invalid(restored, valid, _own(features, restored, owner, keep_own))
    restored = _own(features, restored, owner, keep_own, only_egos=True)
    if restored.is_cuda:
        torch.cuda.synchronize(restored.device)
    decoded = time.perf_counter()
    return Transmission(
        features=restored.to(features.dtype), indices=indices, senders=senders,
        sent_bytes={row: sum(map(len, p)) for row, p in zip(senders, packets)}, stages_sent=stages,
        packets_sent=sum(map(len, packets)), packets_lost=sum(len(p) - len(k) for p, k in zip(packets, kept)),
        encode_seconds=encoded - start, decode_seconds=decoded - encoded, valid=valid,
    )


def _serialize(wire: CodecWire, indices: torch.Tensor, senders: list[int], link: Link,
               frame_id: int, priority: torch.Tensor | None = None) -> list[list[bytes]]:
    """Each sender's packets: one whole-map message, or one packet per tile (tile loss or a
    budget; ``priority`` [len(senders), H, W] orders the tiles under the budget)."""
    if not senders:
        return []
    codes = indices[senders]
    if link.tiled:
        options: dict[str, object] = dict(tile_size=link.tile_size, coding=link.coding or "fixed",
                                          num_stages=link.num_stages, bundle_bytes=link.bundle_bytes)
        if link.max_bytes is not None:
            options.update(max_bytes=link.max_bytes, fill=link.fill)
        return wire.tiles_from_indices(codes, frame_id=frame_id, agent_ids=senders, priority=priority, **options)
    if link.version == 1:
        return [[m] for m in wire.messages_from_indices(codes)]
    messages = wire.messages_from_indices(codes, coding=link.coding or "fixed", num_stages=link.num_stages,
                                          frame_id=frame_id, agent_ids=senders)
    return [[m] for m in messages]


def _drop_lost(packets: list[list[bytes]], link: Link, frame_id: int) -> list[list[bytes]]:
    """The packets that arrive: each tile packet is lost with probability ``link.tile_loss``."""
    if link.tile_loss == 0:
        return packets
    rng = np.random.default_rng([link.seed, frame_id])
    return [[p for p, keep in zip(agent, rng.random(len(agent)) >= link.tile_loss) if keep] for agent in packets]


def _receive(wire: CodecWire, indices: torch.Tensor, senders: list[int], arrived: list[list[bytes]],
             link: Link) -> tuple[torch.Tensor, torch.Tensor | None]:
    """[N, C, H, W] decoded maps (ego rows from their own codes, senders from what arrived)
    and, when tiled, the [N, H, W] mask of pixels that arrived."""
    n, n_q, height, width = indices.shape
    own = indices.cpu().numpy()
    if not link.tiled:
        parsed = {row: wire.parse(p[0]).indices for row, p in zip(senders, arrived)}
        return wire.decode_received([parsed.get(row, own[row]) for row in range(n)]), None
    padded = own.copy()
    counts = np.full((n, height, width), n_q, dtype=np.int64)
    for row, agent_packets in zip(senders, arrived):
        assembler = wire.tile_assembler(height, width)
        for data in agent_packets:
            assembler.add(data)
        assembly = assembler.result()
        padded[row] = assembly.indices if len(assembly.indices) else -1
        counts[row] = assembly.stage_counts
    counts_t = torch.from_numpy(counts)
    return wire.codec.decode_partial(torch.from_numpy(padded), counts_t), counts_t > 0


def _own(features: torch.Tensor, restored: torch.Tensor, owner: list[int], keep_own: bool,
         only_egos: bool = False) -> torch.Tensor:
    """Per row, its sample's ego map (raw with ``keep_own``, else decoded); with
    ``only_egos``, ``restored`` with just the ego rows replaced that way."""
    source = features.to(restored.dtype) if keep_own else restored
    if only_egos:
        if not keep_own:
            return restored
        egos = torch.tensor(sorted(set(owner)), device=restored.device)
        return restored.index_copy(0, egos, source.index_select(0, egos))
    return source[torch.tensor(owner, device=restored.device)]
