"""Where the codec sits inside an OpenCOOD model, and what it recorded on the last forward."""

from __future__ import annotations

from dataclasses import dataclass, field

import torch
from torch import nn

from ..codec import PLAIN_LINK, CodecWire, Link, ReVQomCodec, transmit
from ..codec.link import sample_egos


@dataclass
class SlotRecord:
    """What one slot saw on the last forward pass.

    Attributes:
        num_agents: feature maps in the batch (every agent, ego included).
        channels, height, width: size of one agent's feature map at this slot.
        bits_per_pixel: fixed-rate cost per pixel per agent of what is sent (32 * C for
            raw features; ``n_q' log2 K`` for the ``n_q'`` stages a link sends).
        senders: the rows that transmit (every row but each sample's ego).
        sent_bytes: per sender row, the bytes of its real messages (all packets, before
            loss), when the features went through the wire (eval mode with
            ``wire_in_eval``); else None.
        indices: [N, n_q, H, W] codes (None for raw features), all stages.
        stages_sent: stages of ``indices`` each sender sends (None for raw features).
        codebook_size: K of the codes (None for raw features).
        losses: weighted codec losses of this forward (training).
        packets_sent, packets_lost: the senders' packets (one per message without tiles).
        encode_seconds: every map encoded plus the senders' serialization.
        decode_seconds: the senders' bytes parsed, decoded, loss fallback.
        valid: [N, H, W] bool, pixels that arrived (only with tile loss; ego rows all True).
        selected_pixels: per sender row, the pixels it sends (those whose features are not
            all zero) when the slot takes sparse input (Where2comm's selection); None when
            every pixel is sent.
        raw_channels: channels of the raw features the sent ones stand for, when they differ
            from ``channels`` (OpenCOOD's autoencoder sends C/N of C); None: ``channels``.
        relative_error: forwards off the wire (training): ``||F_hat - F||^2 / ||F||^2`` of the batch
            (a 0-d tensor, not synchronised until read); None otherwise.
    """

    num_agents: int
    channels: int
    height: int
    width: int
    bits_per_pixel: float
    senders: list[int] = field(default_factory=list)
    sent_bytes: dict[int, int] | None = None
    indices: torch.Tensor | None = None
    stages_sent: int | None = None
    codebook_size: int | None = None
    losses: dict[str, torch.Tensor] = field(default_factory=dict)
    packets_sent: int = 0
    packets_lost: int = 0
    encode_seconds: float = 0.0
    decode_seconds: float = 0.0
    valid: torch.Tensor | None = None
    selected_pixels: dict[int, int] | None = None
    raw_channels: int | None = None
    relative_error: torch.Tensor | None = None


class MeasuringSlot(nn.Module):
    """A place in a model where per-agent maps are measured.

    ``ego_rows`` (each sample's first row, set by :class:`ShareEgoRows` before every
    model forward; default row 0, a batch of one frame) tells the ego rows from the
    senders; a call may name its own (``slot(features, ego_rows=[0])`` for a fusion that
    is called once per sample). ``records`` holds one :class:`SlotRecord` per call of the
    current model forward, ``last`` the latest.

    ``sparse_input``: the maps arrive already sparsified (Where2comm's selection): a pixel
    whose features are all zero is not sent, and stays zero at the receiver.
    """

    def __init__(self, sparse_input: bool = False) -> None:
        super().__init__()
        self.sparse_input = sparse_input
        self.records: list[SlotRecord] = []
        self.ego_rows: torch.Tensor | None = None

    @property
    def last(self) -> SlotRecord | None:
        return self.records[-1] if self.records else None

    def begin_forward(self, ego_rows: torch.Tensor | None) -> None:
        """A new model forward: its ego rows, no record yet."""
        self.ego_rows = ego_rows
        self.records = []

    def sent_pixels(self, features: torch.Tensor, senders: list[int]) -> tuple[torch.Tensor | None,
                                                                                 dict[int, int] | None]:
        """With ``sparse_input``: the [N, 1, H, W] mask of pixels that are not all zero, and
        the count each sender sends; else (None, None)."""
        if not self.sparse_input:
            return None, None
        mask = features.detach().abs().amax(dim=1, keepdim=True) > 0
        counts = mask[senders].flatten(1).sum(dim=1).tolist() if senders else []
        return mask, {row: int(n) for row, n in zip(senders, counts)}

    def egos(self, num_rows: int, required: bool = False) -> list[int]:
        """The ego rows of a batch of ``num_rows`` maps (checked to fit it).

        Raises:
            RuntimeError: ``required`` and no ego rows were shared.
            ValueError: the rows do not fit the batch.
        """
        if self.ego_rows is None and required:
            raise RuntimeError("this slot needs the ego rows: build the model with build_model "
                               "(its ShareEgoRows hook reads record_len from the model input)")
        rows = [0] if self.ego_rows is None else [int(r) for r in self.ego_rows]
        sample_egos(num_rows, rows)  # raises when the rows do not fit the batch
        return rows


def _with_rows_of(restored: torch.Tensor, features: torch.Tensor, rows: list[int]) -> torch.Tensor:
    """``restored`` [N, C, H, W] with the maps of ``rows`` taken from ``features`` (same shape)."""
    index = torch.tensor(rows, device=features.device)
    return restored.index_copy(0, index, features.index_select(0, index).to(restored.dtype))


#: what :attr:`CodecSlot.bypass` lets through raw: every map, or the collaborators' only
BYPASS_ROWS = ("all", "collaborators")


class CodecSlot(MeasuringSlot):
    """Compress-and-reconstruct one feature map of every agent: [N, C, H, W] -> same shape.

    Training: the in-graph codec (straight-through, EMA update, losses).
    Evaluation with ``wire_in_eval``: every map is encoded, the senders' codes cross
    ``link`` as real messages (:func:`~revqom_plugin.codec.transmit`) and are decoded
    from the bytes, so fusion sees exactly what a receiver reconstructs and the byte
    counts are those of the real messages; each ego's map is decoded locally.
    ``frozen`` (set by OpenCOOD's ``backbone_fix``): parameters do not train and the
    codebooks are not updated (the codec stays in eval mode).

    Attributes:
        wire: the codec's :class:`~revqom_plugin.codec.CodecWire` (entropy tables).
        link: what the senders' messages go through in evaluation (default: version-1
            fixed-rate messages, nothing lost); a plain attribute, not in the state dict.
        frames: evaluation forwards so far (the frame id of each, which with
            ``link.seed`` fixes its loss pattern).
        keep_ego_features: each ego keeps its own input features (the others are
            reconstructions); the codec still sees every row, so its codebooks and
            losses are as without.
        bypass: evaluation only (a diagnostic, not a codec; one of :data:`BYPASS_ROWS`, None
            for the codec): ``"all"``: every map passes unchanged; ``"collaborators"``: each
            ego's map is coded and decoded as usual (as trained), the collaborators' maps pass
            unchanged, as over a lossless link of raw features. What passes is recorded as raw
            float32 (32 * C bits per pixel). A plain attribute, not in the state dict.
    """

    def __init__(self, codec: ReVQomCodec, wire_in_eval: bool = True, keep_ego_features: bool = False,
                 sparse_input: bool = False) -> None:
        super().__init__(sparse_input)
        self.codec = codec
        self.wire = CodecWire(codec)
        self.wire_in_eval = wire_in_eval
        self.keep_ego_features = keep_ego_features
        self.frozen = False
        self.link: Link = PLAIN_LINK
        self.frames = 0
        self.bypass: str | None = None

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

    def _bypass(self, features: torch.Tensor, egos: list[int]) -> torch.Tensor:
        """The maps as :attr:`bypass` says (evaluation only)."""
        if self.bypass not in BYPASS_ROWS:
            raise ValueError(f"CodecSlot.bypass must be one of {', '.join(BYPASS_ROWS)} or None, got {self.bypass!r}")
        if self.training:
            raise RuntimeError("CodecSlot.bypass is an evaluation diagnostic: set it on a model in eval mode")
        n, c, h, w = features.shape
        senders = [row for row in range(n) if row not in egos]
        self.records.append(SlotRecord(n, c, h, w, 32.0 * c, senders))
        if self.bypass == "all" or self.keep_ego_features or not senders:
            return features
        return _with_rows_of(self.codec(features).features, features, senders)

    def forward(self, features: torch.Tensor, ego_rows: list[int] | None = None) -> torch.Tensor:
        n, c, h, w = features.shape
        egos = self.egos(n, required=self.keep_ego_features) if ego_rows is None else list(ego_rows)
        quantizer = self.codec.quantizer
        if self.bypass is not None:
            return self._bypass(features, egos)
        if not self.training and self.wire_in_eval:
            sent = transmit(self.wire, features, self.link, ego_rows=egos, frame_id=self.frames,
                            keep_own=self.keep_ego_features)
            self.frames += 1
            mask, selected = self.sent_pixels(features, sent.senders)
            bits = self.codec.bits_per_pixel * sent.stages_sent / quantizer.num_stages
            self.records.append(SlotRecord(
                n, c, h, w, bits, sent.senders, sent.sent_bytes, sent.indices, sent.stages_sent,
                quantizer.codebook_size, packets_sent=sent.packets_sent, packets_lost=sent.packets_lost,
                encode_seconds=sent.encode_seconds, decode_seconds=sent.decode_seconds, valid=sent.valid,
                selected_pixels=selected))
            return sent.features if mask is None else sent.features * mask
        out = self.codec(features)
        senders = [row for row in range(n) if row not in egos]
        mask, selected = self.sent_pixels(features, senders)
        with torch.no_grad():
            error = (out.features.float() - features.float()).square().sum() / features.float().square().sum().clamp(
                min=1e-12)
        self.records.append(SlotRecord(n, c, h, w, self.codec.bits_per_pixel, senders, None, out.indices,
                                       quantizer.num_stages, quantizer.codebook_size, out.losses,
                                       selected_pixels=selected, relative_error=error))
        restored = out.features if mask is None else out.features * mask
        if not self.keep_ego_features:
            return restored
        return _with_rows_of(restored, features, egos)


class RawProbeSlot(MeasuringSlot):
    """Identity at a codec's place in an uncompressed model: records the size of the float32
    features it sees (and, with ``sparse_input``, the pixels each sender sends).

    Args:
        sparse_input: the features are Where2comm's selection (zeros are not sent).
        raw_channels: the channels of the raw features these stand for, when they are an
            autoencoder's code (the compression ratio is taken against them).
    """

    def __init__(self, sparse_input: bool = False, raw_channels: int | None = None) -> None:
        super().__init__(sparse_input)
        self.raw_channels = raw_channels

    def forward(self, features: torch.Tensor, ego_rows: list[int] | None = None) -> torch.Tensor:
        n, c, h, w = features.shape
        egos = self.egos(n) if ego_rows is None else list(ego_rows)
        senders = [row for row in range(n) if row not in egos]
        _, selected = self.sent_pixels(features, senders)
        self.records.append(SlotRecord(n, c, h, w, 32.0 * c, senders, selected_pixels=selected,
                                       raw_channels=self.raw_channels))
        return features


class MeasureOutput:
    """Forward hook that shows a module's output to a :class:`RawProbeSlot`, unchanged:
    on OpenCOOD's own autoencoder (``compression: N``) the probe sits on the encoder, so
    what is counted is the C/N float32 channels a collaborator would send."""

    def __init__(self, probe: RawProbeSlot) -> None:
        self.probe = probe

    def __call__(self, module: nn.Module, inputs: tuple, output: torch.Tensor) -> None:
        self.probe(output)


class CompressBeforeFusion:
    """Forward pre-hook for a fusion module ``fuse(x, ...)``: x -> slot(x).

    A hook (not a wrapper module) keeps the fusion module's state-dict keys unchanged,
    so checkpoints of the uncompressed baseline still load. ``per_sample``: the fusion
    module is called once per sample with that sample's agents (ego first), as
    Where2comm's attention fusion is, so row 0 of each call is the ego.
    """

    def __init__(self, slot: nn.Module, per_sample: bool = False) -> None:
        self.slot = slot
        self.per_sample = per_sample

    def __call__(self, module: nn.Module, args: tuple) -> tuple:
        features = self.slot(args[0], ego_rows=[0]) if self.per_sample else self.slot(args[0])
        return (features, *args[1:])


class ShareEgoRows:
    """Forward pre-hook on the whole model: gives its measuring slots the ego rows of the batch.

    OpenCOOD stacks the agents of each sample, ego first, into one [sum(record_len), ...]
    batch, so the egos are rows ``0, r_0, r_0 + r_1, ...`` of ``data_dict["record_len"]``.
    A model input without ``record_len`` leaves ``ego_rows`` None (row 0 only).
    """

    def __init__(self, slots: list[MeasuringSlot]) -> None:
        self.slots = slots

    def __call__(self, module: nn.Module, args: tuple) -> None:
        data = args[0] if args else None
        record_len = data.get("record_len") if isinstance(data, dict) else None
        rows = None
        if record_len is not None:
            lengths = torch.as_tensor(record_len).flatten().long().cpu()
            rows = torch.cat([torch.zeros(1, dtype=torch.long), lengths.cumsum(0)[:-1]])
        for slot in self.slots:
            slot.begin_forward(rows)


class AddCodecOutputs:
    """Forward hook on the whole model: adds ``revqom_losses`` to its output dict, each term
    averaged over a slot's calls of this forward (one per sample for a per-sample fusion)
    and summed over slots."""

    def __init__(self, slots: list[CodecSlot]) -> None:
        self.slots = slots

    def __call__(self, module: nn.Module, inputs: tuple, output: dict) -> dict:
        totals: dict[str, torch.Tensor] = {}
        for slot in self.slots:
            calls = [record.losses for record in slot.records if record.losses]
            for name in calls[0] if calls else ():
                value = sum(losses[name] for losses in calls) / len(calls)
                totals[name] = totals[name] + value if name in totals else value
        output["revqom_losses"] = totals
        return output


class KeepNetworkInEval:
    """Forward pre-hook on the whole model (``revqom.freeze_network``): puts ``modules`` (the
    parts of the network that hold no codec, :func:`codec_free_modules`) in eval mode before
    each forward, so that a training loop's ``model.train()`` changes only the codecs and the
    modules that contain them: BatchNorm statistics stay fixed and dropout stays off."""

    def __init__(self, modules: list[nn.Module]) -> None:
        self.modules = modules

    def __call__(self, module: nn.Module, args: tuple) -> None:
        for part in self.modules:
            part.eval()


def codec_free_modules(model: nn.Module) -> list[nn.Module]:
    """The largest submodules of ``model`` that hold no :class:`CodecSlot`: together with the
    slots and the modules on the way to them, they make up the model."""
    parts: list[nn.Module] = []
    for child in model.children():
        if isinstance(child, CodecSlot):
            continue
        if any(isinstance(m, CodecSlot) for m in child.modules()):
            parts += codec_free_modules(child)
        else:
            parts.append(child)
    return parts


def codec_slots(model: nn.Module) -> list[CodecSlot]:
    """Every codec slot in a model (unwraps DDP), in registration order."""
    model = getattr(model, "module", model)
    return [m for m in model.modules() if isinstance(m, CodecSlot)]


def network_parameters(model: nn.Module) -> list[nn.Parameter]:
    """Every parameter of ``model`` outside its codecs: the network's (unwraps DDP)."""
    codec = {id(p) for slot in codec_slots(model) for p in slot.codec.parameters()}
    return [p for p in model.parameters() if id(p) not in codec]


def measuring_slots(model: nn.Module) -> list[MeasuringSlot]:
    """Codec slots and raw probes, in registration order."""
    model = getattr(model, "module", model)
    return [m for m in model.modules() if isinstance(m, MeasuringSlot)]
