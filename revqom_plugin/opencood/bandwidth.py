"""Communication per agent and frame, counted the same way for every method.

* raw intermediate features: 32 bits x C per BEV pixel, at the place the codec would sit;
* ReVQom: the byte length of the real serialized messages (header and CRC included);
* Where2comm: selected pixels x C x 32 bits (from the model's ``com`` rate);
* no collaboration: 0.

Several slots (attentive fusion's per-scale codecs) add up. ``bits_per_pixel`` divides
the bits of one agent-frame by the pixels of the first (finest) slot's map.
"""

from __future__ import annotations

from dataclasses import dataclass

from .slots import SlotRecord


@dataclass
class BandwidthMeter:
    """Running totals over frames."""

    agent_frames: int = 0
    frames: int = 0
    bits: float = 0.0
    raw_bits: float = 0.0
    pixels: float = 0.0

    def add_frame(self, records: list[SlotRecord], selected_fraction: float | None = None) -> None:
        """One frame's slot records; ``selected_fraction`` is Where2comm's ``com`` rate."""
        if not records:
            return
        agents = records[0].num_agents
        self.frames += 1
        self.agent_frames += agents
        self.pixels += agents * records[0].height * records[0].width
        for record in records:
            raw = 32.0 * record.channels * record.height * record.width * record.num_agents
            self.raw_bits += raw
            if record.message_bytes is not None:
                self.bits += 8.0 * sum(record.message_bytes)
            elif selected_fraction is not None:
                self.bits += raw * selected_fraction
            else:
                self.bits += record.bits_per_pixel * record.height * record.width * record.num_agents

    def summary(self) -> dict[str, float]:
        if self.agent_frames == 0:
            return {"bits_per_pixel": 0.0, "bytes_per_agent_frame": 0.0, "compression_ratio": float("inf"),
                    "raw_bytes_per_agent_frame": 0.0}
        per_agent_bits = self.bits / self.agent_frames
        return {
            "bits_per_pixel": self.bits / self.pixels,
            "bytes_per_agent_frame": per_agent_bits / 8.0,
            "raw_bytes_per_agent_frame": self.raw_bits / self.agent_frames / 8.0,
            "compression_ratio": self.raw_bits / self.bits if self.bits else float("inf"),
        }
