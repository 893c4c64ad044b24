"""Evaluating through a channel: stage prefix, entropy coding and tile packet loss.

:class:`WireChannel` says what collaborators' messages go through; set it on every
:class:`~.slots.CodecSlot` (``slot.channel``) and the slots send rows 1.. of each
frame through it in evaluation (see :meth:`~.slots.CodecSlot.forward`).
:func:`fit_tables_on_split` learns the entropy tables from training-split code usage,
as a deployment would ship them with the codebooks. :class:`WireStatistics` adds up
what the collaborators' codes cost over an evaluation.
"""

from __future__ import annotations

import copy
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
import torch
from torch import nn
from torch.utils.data import DataLoader

from ..bitstream.tiles import CODINGS
from .datasets import build_dataset
from .slots import CodecSlot, codec_slots
from .train import to_device


@dataclass(frozen=True)
class WireChannel:
    """What collaborators' messages go through in evaluation (ego row 0 is never transmitted).

    Attributes:
        coding: version-2 message coding, ``fixed``, ``entropy``, ``context`` or ``auto``
            (all but ``fixed`` need entropy tables on the codecs).
        num_stages: stage prefix each collaborator sends (None: all n_q).
        tile_loss: probability that each tile packet of a collaborator is lost, in [0, 1);
            0 sends one whole-map message per agent.
        tile_size: tile edge in feature-map pixels when ``tile_loss > 0``.
        seed: loss pattern seed; a slot's frame ``f`` draws from ``default_rng([seed, f])``.
    """

    coding: str = "fixed"
    num_stages: int | None = None
    tile_loss: float = 0.0
    tile_size: int = 8
    seed: int = 0

    def __post_init__(self) -> None:
        if self.coding not in CODINGS:
            raise ValueError(f"coding must be one of {CODINGS}, got {self.coding!r}")
        if self.num_stages is not None and self.num_stages < 1:
            raise ValueError(f"num_stages must be >= 1 (or None for all), got {self.num_stages}")
        if not 0.0 <= self.tile_loss < 1.0:
            raise ValueError(f"tile_loss must be in [0, 1), got {self.tile_loss}")
        if self.tile_size < 1:
            raise ValueError(f"tile_size must be >= 1, got {self.tile_size}")
        if self.seed < 0:
            raise ValueError(f"seed must be >= 0, got {self.seed}")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def fit_tables_on_split(model: nn.Module, hypes: dict, num_frames: int, context: bool = False,
                        num_workers: int = 0, frame_seed: int = 0) -> int:
    """Fit and attach every codec slot's entropy tables on training-split code usage.

    Runs ``model`` (eval mode, no grad, no channel) over the first ``num_frames`` frames
    of ``hypes["root_dir"]`` (test collate, batch 1, no augmentation, each frame's point
    shuffle seeded by ``frame_seed`` and its index), collects each slot's codes of all
    agents ([N, n_q, H, W] per frame) and calls
    ``slot.codec.fit_entropy_tables(codes, context=context)``.

    Returns:
        frames used (fewer than ``num_frames`` when the split is shorter).
    """
    slots = codec_slots(model)
    if not slots:
        raise ValueError("the model has no ReVQom codec slot to fit entropy tables for")
    if num_frames < 1:
        raise ValueError(f"num_frames must be >= 1, got {num_frames}")
    train_hypes = copy.deepcopy(hypes)
    train_hypes["validate_dir"] = hypes["root_dir"]  # train=False reads validate_dir without augmentation
    dataset = build_dataset(train_hypes, visualize=False, train=False, frame_seed=frame_seed)
    loader = DataLoader(dataset, batch_size=1, shuffle=False, num_workers=num_workers,
                        collate_fn=dataset.collate_batch_test)
    device = next(model.parameters()).device
    channels = [slot.channel for slot in slots]
    codes: list[list[torch.Tensor]] = [[] for _ in slots]
    was_training = model.training
    model.eval()
    used = 0
    try:
        for slot in slots:
            slot.channel = None
        with torch.no_grad():
            for batch in loader:
                if used >= num_frames:
                    break
                model(to_device(batch, device)["ego"])
                for store, slot in zip(codes, slots):
                    store.append(slot.last.indices.cpu())
                used += 1
    finally:
        for slot, channel in zip(slots, channels):
            slot.channel = channel
        model.train(was_training)
    if not used:
        raise ValueError(f"no frames in the training split {hypes['root_dir']}")
    for slot, maps in zip(slots, codes):
        slot.codec.fit_entropy_tables(maps, context=context)
    return used


@dataclass
class WireStatistics:
    """Running totals over frames of the collaborators' codes and messages (all slots).

    Attributes:
        histograms: per slot, [s, K] counts of the collaborators' codes of the stages
            they send (s = the channel's prefix, else n_q).
        pixels: collaborator pixels of the first slot's map (the meter's denominator).
        messages: collaborator messages (one per slot and agent-frame).
        packets_sent, packets_lost: through the channel.
        encode_seconds, decode_seconds: collaborators' features -> bytes -> features.
    """

    histograms: list[np.ndarray] = field(default_factory=list)
    pixels: float = 0.0
    messages: int = 0
    packets_sent: int = 0
    packets_lost: int = 0
    encode_seconds: float = 0.0
    decode_seconds: float = 0.0

    def add_frame(self, slots: list[CodecSlot], ego_rows: tuple[int, ...] = (0,)) -> None:
        """The ``last`` records of one frame's slots (rows not in ``ego_rows`` are collaborators)."""
        records = [(slot, slot.last) for slot in slots if slot.last is not None and slot.last.indices is not None]
        if not records:
            return
        first = records[0][1]
        senders = [row for row in range(first.num_agents) if row not in ego_rows]
        self.pixels += len(senders) * first.height * first.width
        for i, (slot, record) in enumerate(records):
            stages = record.indices.shape[1] if slot.channel is None or slot.channel.num_stages is None \
                else slot.channel.num_stages
            size = slot.codec.quantizer.codebook_size
            codes = record.indices[senders, :stages].cpu().numpy()
            counts = np.stack([np.bincount(codes[:, s].ravel(), minlength=size) for s in range(stages)])
            if i == len(self.histograms):
                self.histograms.append(counts)
            else:
                self.histograms[i] += counts
            self.messages += len(senders)
            self.packets_sent += record.packets_sent
            self.packets_lost += record.packets_lost
            self.encode_seconds += record.encode_seconds
            self.decode_seconds += record.decode_seconds

    def summary(self, slots: list[CodecSlot], channel: WireChannel | None = None) -> dict[str, Any]:
        """Bits per pixel per agent of ideal order-0 coders, and the channel's counts.

        ``index_entropy_bits_per_pixel``: empirical order-0 entropy of the codes (each
        stage's histogram), summed over stages and slots; ``table_entropy_bits_per_pixel``
        (all slots with tables): their cross-entropy under the shipped order-0 tables.
        With ``channel``: its fields, ``packets_sent``, ``packets_lost``,
        ``lost_fraction`` and ms per collaborator message to encode and to decode.
        """
        out: dict[str, Any] = {}
        if self.pixels:
            empirical, shipped = 0.0, 0.0
            tables = [slot.codec.entropy_tables for slot in slots]
            for counts, table in zip(self.histograms, tables):
                totals = counts.sum(axis=1, keepdims=True)
                with np.errstate(divide="ignore", invalid="ignore"):
                    empirical += float(np.where(counts > 0, -counts * np.log2(counts / totals), 0.0).sum())
                if table is not None:
                    shipped += float(-(counts * np.log2(table.order0_probabilities[: len(counts)])).sum())
            out["index_entropy_bits_per_pixel"] = empirical / self.pixels
            if tables and all(table is not None for table in tables):
                out["table_entropy_bits_per_pixel"] = shipped / self.pixels
        if channel is not None:
            messages = max(1, self.messages)
            out.update(
                channel=channel.to_dict(),
                packets_sent=self.packets_sent,
                packets_lost=self.packets_lost,
                lost_fraction=self.packets_lost / self.packets_sent if self.packets_sent else 0.0,
                encode_ms_per_message=1000.0 * self.encode_seconds / messages,
                decode_ms_per_message=1000.0 * self.decode_seconds / messages,
            )
        return out
