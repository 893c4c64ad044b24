"""Where the codec sits inside an OpenCOOD model, and what it recorded on the last forward."""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
import torch
from torch import nn

from ..bitstream import encode_tiles, message_size
from ..codec import ReVQomCodec
from ..codec.resilience import fallback_invalid

if TYPE_CHECKING:
    from .channel import WireChannel


@dataclass
class SlotRecord:
    """What one slot saw on the last forward pass.

    Attributes:
        num_agents: feature maps in the batch (every agent, ego included).
        channels, height, width: size of one agent's feature map at this slot.
        bits_per_pixel: fixed-rate cost per pixel per agent (32 * C for raw features).
        message_bytes: byte length of each agent's serialized message when the features
            went through real messages (eval mode with ``wire_in_eval``), else None;
            through a channel, the bytes sent (all packets, before loss).
        indices: [N, n_q, H, W] codes (None for raw features), all stages.
        losses: weighted codec losses of this forward (training).
        packets_sent, packets_lost: collaborators' packets through a channel (one per
            message without tile loss).
        encode_seconds: collaborators' features -> bytes (encoder and serialization).
        decode_seconds: collaborators' bytes -> features (parsing, decoder, fallback).
        valid: [N, H, W] bool, pixels that arrived (only with tile loss; row 0 all True).
    """

    num_agents: int
    channels: int
    height: int
    width: int
    bits_per_pixel: float
    message_bytes: list[int] | None = None
    indices: torch.Tensor | None = None
    losses: dict[str, torch.Tensor] = field(default_factory=dict)
    packets_sent: int = 0
    packets_lost: int = 0
    encode_seconds: float = 0.0
    decode_seconds: float = 0.0
    valid: torch.Tensor | None = None


class CodecSlot(nn.Module):
    """Compress-and-reconstruct one feature map of every agent: [N, C, H, W] -> same shape.

    Training: the in-graph codec (straight-through, EMA update, losses).
    Evaluation with ``wire_in_eval``: ``compress`` to bytes, then ``decompress``, so the
    features used for fusion are exactly those a receiver would reconstruct, and the
    recorded byte counts are those of the real messages.
    ``frozen`` (set by OpenCOOD's ``backbone_fix``): parameters do not train and the
    codebooks are not updated (the codec stays in eval mode).

    ``channel`` (a plain attribute, not in the state dict): in evaluation with
    ``wire_in_eval``, collaborators' messages (rows 1.., a batch of one frame) go
    through this :class:`~.channel.WireChannel`; row 0, the ego, is decoded locally.
    ``wire_frames`` counts those forwards (the frame id and loss seed of each).

    ``keep_ego_features``: the ego rows of the output are the input features themselves
    (the others are reconstructions); the codec still sees every row, so its codebooks
    and losses are as without. The ego rows come from ``ego_rows`` ([B] int64, the
    first row of each sample), which :class:`ShareEgoRows` sets from the model input's
    ``record_len`` before every forward.
    """

    def __init__(self, codec: ReVQomCodec, wire_in_eval: bool = True, keep_ego_features: bool = False) -> None:
        super().__init__()
        self.codec = codec
        self.wire_in_eval = wire_in_eval
        self.keep_ego_features = keep_ego_features
        self.frozen = False
        self.last: SlotRecord | None = None
        self.channel: WireChannel | None = None
        self.wire_frames = 0
        self.ego_rows: torch.Tensor | None = None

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
        if not self.training and self.wire_in_eval and self.channel is not None:
            return self._through_channel(features, self.channel)
        if not self.training and self.wire_in_eval:
            indices = self.codec.encode(features)
            messages = self.codec.messages_from_indices(indices)
            restored = self.codec.decompress(messages).to(features.dtype)
            self.last = SlotRecord(n, c, h, w, bits, [len(m) for m in messages], indices)
            return self._with_own_ego(restored, features)
        out = self.codec(features)
        self.last = SlotRecord(n, c, h, w, bits, None, out.indices, out.losses)
        return self._with_own_ego(out.features, features)

    def _with_own_ego(self, reconstructed: torch.Tensor, features: torch.Tensor) -> torch.Tensor:
        """``reconstructed`` with its ego rows taken from ``features`` when ``keep_ego_features``."""
        if not self.keep_ego_features:
            return reconstructed
        if self.ego_rows is None:
            raise RuntimeError("keep_ego_features needs the ego rows: build the model with build_model "
                               "(its ShareEgoRows hook reads record_len from the model input)")
        rows = self.ego_rows
        if rows.numel() and int(rows.max()) >= features.shape[0]:  # checked on the CPU copy: no device sync
            raise ValueError(f"ego rows {rows.tolist()} do not fit a batch of {features.shape[0]} feature maps")
        rows = rows.to(features.device)
        return reconstructed.index_copy(0, rows, features.index_select(0, rows).to(reconstructed.dtype))

    def _through_channel(self, features: torch.Tensor, channel: WireChannel) -> torch.Tensor:
        """[N, C, H, W] (row 0 the ego) -> what the ego has after the channel, same shape."""
        codec, quantizer = self.codec, self.codec.quantizer
        n, c, h, w = features.shape
        frame = self.wire_frames
        self.wire_frames += 1
        ego_indices = codec.encode(features[:1])
        ego = features[:1] if self.keep_ego_features else codec.decode(ego_indices)
        stages = quantizer.num_stages if channel.num_stages is None else channel.num_stages
        bits = codec.bits_per_pixel * stages / quantizer.num_stages
        sizes = [message_size(quantizer.num_stages, h, w, quantizer.codebook_size)]
        if n == 1:
            self.last = SlotRecord(n, c, h, w, bits, sizes, ego_indices)
            return ego.to(features.dtype)
        agents = list(range(1, n))
        start = time.perf_counter()
        indices = codec.encode(features[1:])
        valid = None
        if channel.tile_loss == 0:
            messages = codec.messages_from_indices(indices, coding=channel.coding, num_stages=channel.num_stages,
                                                   frame_id=frame, agent_ids=agents)
            encoded = time.perf_counter()
            restored = codec.decompress(messages)
            sent, packets, lost = [len(m) for m in messages], len(messages), 0
        else:
            code_set = codec.codebook_set()
            packets_per_agent = [
                encode_tiles(agent_indices, code_set, tile_size=channel.tile_size, coding=channel.coding,
                             num_stages=channel.num_stages, frame_id=frame, agent_id=agent)
                for agent_indices, agent in zip(indices.cpu().numpy(), agents)
            ]
            encoded = time.perf_counter()
            rng = np.random.default_rng([channel.seed, frame])
            parts, masks, lost = [], [], 0
            for agent_packets in packets_per_agent:
                keep = rng.random(len(agent_packets)) >= channel.tile_loss
                lost += int((~keep).sum())
                part, mask, _ = codec.decompress_tiles([p for p, k in zip(agent_packets, keep) if k], h, w)
                parts.append(part)
                masks.append(mask)
            valid = torch.cat([torch.ones(1, h, w, dtype=torch.bool), *masks])
            restored = fallback_invalid(torch.cat(parts), valid[1:], ego)
            sent = [sum(len(p) for p in agent_packets) for agent_packets in packets_per_agent]
            packets = sum(len(agent_packets) for agent_packets in packets_per_agent)
        if restored.is_cuda:
            torch.cuda.synchronize(restored.device)
        decoded = time.perf_counter()
        self.last = SlotRecord(
            n, c, h, w, bits, sizes + sent, torch.cat([ego_indices, indices]), packets_sent=packets,
            packets_lost=lost, encode_seconds=encoded - start, decode_seconds=decoded - encoded, valid=valid,
        )
        return torch.cat([ego, restored.to(ego.dtype)]).to(features.dtype)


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


class ShareEgoRows:
    """Forward pre-hook on the whole model: gives every codec slot the ego rows of the batch.

    OpenCOOD stacks the agents of each sample, ego first, into one [sum(record_len), ...]
    batch, so the egos are rows ``0, r_0, r_0 + r_1, ...`` of ``data_dict["record_len"]``.
    A model input without ``record_len`` leaves ``ego_rows`` None.
    """

    def __call__(self, module: nn.Module, args: tuple) -> None:
        data = args[0] if args else None
        record_len = data.get("record_len") if isinstance(data, dict) else None
        rows = None
        if record_len is not None:
            lengths = torch.as_tensor(record_len).flatten().long().cpu()
            rows = torch.cat([torch.zeros(1, dtype=torch.long), lengths.cumsum(0)[:-1]])
        for slot in codec_slots(module):
            slot.ego_rows = rows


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
