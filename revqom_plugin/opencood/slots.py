"""Where the codec sits inside an OpenCOOD model, and what it recorded on the last forward."""

from __future__ import annotations

from dataclasses import dataclass, field

import torch
from torch import nn

from ..codec import ReVQomCodec


@dataclass
class SlotRecord:
    """What one slot saw on the last forward pass.

    Attributes:
        num_agents: feature maps in the batch (every agent, ego included).
        channels, height, width: size of one agent's feature map at this slot.
        bits_per_pixel: fixed-rate cost per pixel per agent (32 * C for raw features).
        message_bytes: byte length of each agent's serialized message when the features
            went through real messages (eval mode with ``wire_in_eval``), else None.
        indices: [N, n_q, H, W] codes (None for raw features).
        losses: weighted codec losses of this forward (training).
    """

    num_agents: int
    channels: int
    height: int
    width: int
    bits_per_pixel: float
    message_bytes: list[int] | None = None
    indices: torch.Tensor | None = None
    losses: dict[str, torch.Tensor] = field(default_factory=dict)


class CodecSlot(nn.Module):
    """Compress-and-reconstruct one feature map of every agent: [N, C, H, W] -> same shape.

    Training: the in-graph codec (straight-through, EMA update, losses).
    Evaluation with ``wire_in_eval``: ``compress`` to bytes, then ``decompress``, so the
    features used for fusion are exactly those a receiver would reconstruct, and the
    recorded byte counts are those of the real messages.
    ``frozen`` (set by OpenCOOD's ``backbone_fix``): parameters do not train and the
    codebooks are not updated (the codec stays in eval mode).
    """

    def __init__(self, codec: ReVQomCodec, wire_in_eval: bool = True) -> None:
        super().__init__()
        self.codec = codec
        self.wire_in_eval = wire_in_eval
        self.frozen = False
        self.last: SlotRecord | None = None

    def freeze(self) -> None:
        self.frozen = True
        for parameter in self.codec.parameters():
            parameter.requires_grad = False
        self.codec.eval()

    def train(self, mode: bool = True) -> CodecSlot:
        super().train(mode)
        if self.frozen:
            self.codec.eval()
        return self

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        n, c, h, w = features.shape
        bits = self.codec.bits_per_pixel
        if not self.training and self.wire_in_eval:
            indices = self.codec.encode(features)
            messages = self.codec.messages_from_indices(indices)
            restored = self.codec.decompress(messages).to(features.dtype)
            self.last = SlotRecord(n, c, h, w, bits, [len(m) for m in messages], indices)
            return restored
        out = self.codec(features)
        self.last = SlotRecord(n, c, h, w, bits, None, out.indices, out.losses)
        return out.features


class RawProbeSlot(nn.Module):
    """Identity at a codec's place in an uncompressed model: records the raw feature size."""

    def __init__(self) -> None:
        super().__init__()
        self.last: SlotRecord | None = None

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        n, c, h, w = features.shape
        self.last = SlotRecord(n, c, h, w, 32.0 * c)
        return features


class CompressBeforeFusion:
    """Forward pre-hook for a fusion module ``fuse(x, record_len)``: x -> slot(x).

    A hook (not a wrapper module) keeps the fusion module's state-dict keys unchanged,
    so checkpoints of the uncompressed baseline still load.
    """

    def __init__(self, slot: nn.Module) -> None:
        self.slot = slot

    def __call__(self, module: nn.Module, args: tuple) -> tuple:
        return (self.slot(args[0]), *args[1:])


class AddCodecOutputs:
    """Forward hook on the whole model: adds ``revqom_losses`` (summed over slots) to its output dict."""

    def __call__(self, module: nn.Module, inputs: tuple, output: dict) -> dict:
        totals: dict[str, torch.Tensor] = {}
        for slot in codec_slots(module):
            if slot.last is None:
                continue
            for name, value in slot.last.losses.items():
                totals[name] = totals[name] + value if name in totals else value
        output["revqom_losses"] = totals
        return output


def codec_slots(model: nn.Module) -> list[CodecSlot]:
    """Every codec slot in a model (unwraps DDP), in registration order."""
    model = getattr(model, "module", model)
    return [m for m in model.modules() if isinstance(m, CodecSlot)]


def measuring_slots(model: nn.Module) -> list[nn.Module]:
    """Codec slots and raw probes, in registration order."""
    model = getattr(model, "module", model)
    return [m for m in model.modules() if isinstance(m, (CodecSlot, RawProbeSlot))]
