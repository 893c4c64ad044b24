"""What the senders' maps cost over an evaluation: bytes, code statistics, link counts.

Communication is counted the same way for every method, per **transmitting** agent and
frame: only collaborators transmit (each record's ``senders``), so an ego's own map is
never counted, even though OpenCOOD runs its compressor on it too.

* raw intermediate features: 32 bits x C per BEV pixel, at the place the codec would sit;
* ReVQom: the byte length of the real serialized messages (headers and CRCs included);
* Where2comm: at every fused scale, the pixels each collaborator sends (those its
  selection left non-zero, :attr:`~.slots.SlotRecord.selected_pixels`) x C x 32 bits;
* Where2comm + ReVQom: the indices of the sent pixels only, ``n_q log2 K`` bits each,
  plus a 1-bit-per-pixel selection map and the 38-byte message overhead, per scale (the
  dense ReVQom message size and Where2comm's raw size are reported alongside);
* no collaboration: 0.

Several slots (attentive fusion's per-scale codecs) add up. ``bits_per_pixel`` divides
the bits of one agent-frame by the pixels of the first (finest) slot's map. For ReVQom
models the meter also keeps per-stage histograms of the senders' codes, whose order-0
entropy (and cross-entropy under the shipped tables) says what an ideal coder would spend.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..bitstream import OVERHEAD_BYTES, EntropyTables
from ..codec import Link
from .slots import SlotRecord


@dataclass
class CommunicationMeter:
    """Running totals over frames (bits of the senders' messages, their codes, the link's packets)."""

    agent_frames: int = 0
    frames: int = 0
    bits: float = 0.0
    raw_bits: float = 0.0
    dense_message_bits: float = 0.0
    selected_raw_bits: float = 0.0
    pixels: float = 0.0
    sparse: bool = False
    histograms: list[np.ndarray] = field(default_factory=list)
    messages: int = 0
    packets_sent: int = 0
    packets_lost: int = 0
    encode_seconds: float = 0.0
    decode_seconds: float = 0.0
    tiled_pixels: float = 0.0
    arrived_pixels: float = 0.0

    def add_frame(self, records: list[SlotRecord]) -> None:
        """One frame's slot records (``slot.records`` of the model's codec slots and raw
        probes: what each saw of the frame's agents, ego included)."""
        if not records:
            return
        first = records[0]
        senders = first.senders
        self.frames += 1
        self.agent_frames += len(senders)
        self.pixels += len(senders) * first.height * first.width
        if not senders:
            return
        if first.valid is not None:
            self.tiled_pixels += len(senders) * first.height * first.width
            self.arrived_pixels += float(first.valid[senders].sum())
        for record in records:
            self._add_bits(record)
        self._add_codes([record for record in records if record.indices is not None])

    def _add_bits(self, record: SlotRecord) -> None:
        senders = record.senders
        raw_channels = record.raw_channels or record.channels
        self.raw_bits += 32.0 * raw_channels * record.height * record.width * len(senders)
        selected = None
        if record.selected_pixels is not None:
            selected = float(sum(record.selected_pixels[row] for row in senders))
            self.selected_raw_bits += 32.0 * record.channels * selected
            self.sparse = True
        if record.sent_bytes is not None:
            dense = 8.0 * sum(record.sent_bytes[row] for row in senders)
            self.dense_message_bits += dense
            if selected is not None:
                overhead = len(senders) * (record.height * record.width + 8.0 * OVERHEAD_BYTES)
                self.bits += selected * record.bits_per_pixel + overhead
            else:
                self.bits += dense
        elif selected is not None:
            self.bits += 32.0 * record.channels * selected
        else:
            self.bits += record.bits_per_pixel * record.height * record.width * len(senders)
        self.messages += len(senders) if record.indices is not None else 0
        self.packets_sent += record.packets_sent
        self.packets_lost += record.packets_lost
        self.encode_seconds += record.encode_seconds
        self.decode_seconds += record.decode_seconds

    def _add_codes(self, records: list[SlotRecord]) -> None:
        """Per-stage histograms of the senders' codes of the stages they send."""
        for i, record in enumerate(records):
            stages = record.stages_sent
            codes = record.indices[record.senders, :stages].cpu().numpy()
            counts = np.stack([np.bincount(codes[:, s].ravel(), minlength=record.codebook_size)
                               for s in range(stages)])
            if i == len(self.histograms):
                self.histograms.append(counts)
            else:
                self.histograms[i] += counts

    def summary(self) -> dict[str, float | int | None]:
        """``bits_per_pixel``, ``bytes_per_agent_frame``, ``raw_bytes_per_agent_frame``,
        ``compression_ratio``, ``transmitting_agent_frames`` (and the dense / Where2comm
        counts when there are some)."""
        if self.agent_frames == 0:
            return {"bits_per_pixel": 0.0, "bytes_per_agent_frame": 0.0, "compression_ratio": None,
                    "raw_bytes_per_agent_frame": 0.0, "transmitting_agent_frames": 0}
        out: dict[str, float | int | None] = {
            "bits_per_pixel": self.bits / self.pixels,
            "bytes_per_agent_frame": self.bits / self.agent_frames / 8.0,
            "raw_bytes_per_agent_frame": self.raw_bits / self.agent_frames / 8.0,
            "compression_ratio": self.raw_bits / self.bits if self.bits else None,
            "transmitting_agent_frames": self.agent_frames,
        }
        if self.dense_message_bits:
            out["dense_message_bytes_per_agent_frame"] = self.dense_message_bits / self.agent_frames / 8.0
        if self.sparse:
            out["where2comm_selected_raw_bytes_per_agent_frame"] = self.selected_raw_bits / self.agent_frames / 8.0
        return out

    def code_summary(self, tables: list[EntropyTables | None], link: Link | None = None) -> dict[str, Any]:
        """Bits per pixel per agent of ideal order-0 coders, and the link's counts.

        ``index_entropy_bits_per_pixel``: empirical order-0 entropy of the codes (each
        stage's histogram), summed over stages and slots; ``table_entropy_bits_per_pixel``
        (every codec slot has ``tables``, one entry per slot): their cross-entropy under
        the shipped order-0 tables. ``top_code_share_per_stage`` and ``codes_used_per_stage``
        (first codec slot): the share of the senders' pixels on each stage's most used code,
        and how many of the K codes each stage used.
        With ``link``: its fields, ``packets_sent``, ``packets_lost``, ``lost_fraction``
        and ms per sender message to encode and to decode; a tiled link (tile loss or a
        budget) adds ``arrived_pixel_fraction``, the share of the senders' pixels (first
        slot) that reached the receiver.
        """
        out: dict[str, Any] = {}
        if self.pixels and self.histograms:
            empirical, shipped = 0.0, 0.0
            for counts, table in zip(self.histograms, tables):
                totals = counts.sum(axis=1, keepdims=True)
                with np.errstate(divide="ignore", invalid="ignore"):
                    empirical += float(np.where(counts > 0, -counts * np.log2(counts / totals), 0.0).sum())
                if table is not None:
                    shipped += float(-(counts * np.log2(table.order0_probabilities[: len(counts)])).sum())
            out["index_entropy_bits_per_pixel"] = empirical / self.pixels
            first = self.histograms[0]
            out["top_code_share_per_stage"] = (first.max(axis=1) / np.maximum(first.sum(axis=1), 1)).tolist()
            out["codes_used_per_stage"] = (first > 0).sum(axis=1).tolist()
            if tables and all(table is not None for table in tables):
                out["table_entropy_bits_per_pixel"] = shipped / self.pixels
        if link is not None:
            messages = max(1, self.messages)
            out.update(
                link=link.to_dict(),
                packets_sent=self.packets_sent,
                packets_lost=self.packets_lost,
                lost_fraction=self.packets_lost / self.packets_sent if self.packets_sent else 0.0,
                encode_ms_per_message=1000.0 * self.encode_seconds / messages,
                decode_ms_per_message=1000.0 * self.decode_seconds / messages,
            )
            if self.tiled_pixels:
                out["arrived_pixel_fraction"] = self.arrived_pixels / self.tiled_pixels
        return out
