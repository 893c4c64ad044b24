"""Communication per transmitting agent and frame, counted the same way for every method.

Only collaborators transmit: the ego's own map (row 0 of a batch of one frame, as
OpenCOOD's test collate makes it) is never counted, even though OpenCOOD runs its
compressor on it too.

* raw intermediate features: 32 bits x C per BEV pixel, at the place the codec would sit;
* ReVQom: the byte length of the real serialized messages (header and CRC included);
* Where2comm: selected pixels x C x 32 bits, from the model's ``comm_masks`` when it
  reports them, else its ``com`` rate applied to the collaborators' raw size;
* Where2comm + ReVQom: the indices of the selected pixels only, ``n_q log2 K`` bits each,
  plus a 1-bit-per-pixel selection map and the 38-byte message overhead (the dense
  ReVQom message size and Where2comm's raw size are reported alongside);
* no collaboration: 0.

Several slots (attentive fusion's per-scale codecs) add up. ``bits_per_pixel`` divides
the bits of one agent-frame by the pixels of the first (finest) slot's map.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from ..bitstream import OVERHEAD_BYTES
from .slots import SlotRecord


@dataclass
class BandwidthMeter:
    """Running totals over frames (bits of collaborators' messages)."""

    agent_frames: int = 0
    frames: int = 0
    bits: float = 0.0
    raw_bits: float = 0.0
    dense_message_bits: float = 0.0
    selected_raw_bits: float = 0.0
    pixels: float = 0.0
    sparse: bool = False

    def add_frame(
        self,
        records: list[SlotRecord],
        ego_rows: tuple[int, ...] = (0,),
        selected_fraction: float | None = None,
        selection_masks: torch.Tensor | None = None,
    ) -> None:
        """One frame's slot records.

        Args:
            records: what each slot saw (all agents of the frame, ego included).
            ego_rows: rows of the batch that are the ego (not transmitted).
            selected_fraction: Where2comm's ``com`` rate (used without masks).
            selection_masks: Where2comm's ``comm_masks`` [N, 1, H, W] (0/1) at the
                first slot's resolution.
        """
        if not records:
            return
        first = records[0]
        senders = [row for row in range(first.num_agents) if row not in ego_rows]
        self.frames += 1
        self.agent_frames += len(senders)
        self.pixels += len(senders) * first.height * first.width
        if not senders:
            return
        for record in records:
            raw = 32.0 * record.channels * record.height * record.width * len(senders)
            self.raw_bits += raw
            if selection_masks is not None:
                selected = float(selection_masks[senders].sum())
                self.selected_raw_bits += 32.0 * record.channels * selected
                self.sparse = True
            if record.message_bytes is not None:
                dense = 8.0 * sum(record.message_bytes[row] for row in senders)
                self.dense_message_bits += dense
                if selection_masks is not None:
                    overhead = len(senders) * (record.height * record.width + 8.0 * OVERHEAD_BYTES)
                    self.bits += selected * record.bits_per_pixel + overhead
                else:
                    self.bits += dense
            elif selection_masks is not None:
                self.bits += 32.0 * record.channels * selected
            elif selected_fraction is not None:
                self.bits += raw * selected_fraction
            else:
                self.bits += record.bits_per_pixel * record.height * record.width * len(senders)

    def summary(self) -> dict[str, float | None]:
        if self.agent_frames == 0:
            return {"bits_per_pixel": 0.0, "bytes_per_agent_frame": 0.0, "compression_ratio": None,
                    "raw_bytes_per_agent_frame": 0.0, "transmitting_agent_frames": 0}
        out: dict[str, float | None] = {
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
