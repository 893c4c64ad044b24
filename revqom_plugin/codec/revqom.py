"""ReVQom: 1x1 bottleneck + residual VQ + channel expansion, with index-only messages."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import torch
from torch import nn

from ..bitstream import (
    Assembly,
    CodebookSet,
    EntropyTables,
    InconsistentMessageError,
    Message,
    MessageError,
    MessageV2,
    TileAssembler,
    bits_for_codebook_size,
    decode_message,
    encode_frame,
    encode_message,
    encode_tiles,
    fit_tables,
    load_codebooks,
    save_codebooks,
)
from .rvq import ResidualVQ


@dataclass
class CodecOutput:
    """What :meth:`ReVQomCodec.forward` returns.

    Attributes:
        features: [N, C, H, W] reconstruction of the input features.
        indices: [N, n_q, H, W] int64 codes that would be transmitted.
        losses: weighted scalar losses to add to the task loss: ``commit``, ``ortho`` and,
            when ``recon_weight > 0``, ``recon``.
        bits_per_pixel: fixed-rate cost, ``n_q * log2(K)`` bits per BEV pixel per agent.
    """

    features: torch.Tensor
    indices: torch.Tensor
    losses: dict[str, torch.Tensor] = field(default_factory=dict)
    bits_per_pixel: float = 0.0


def _masked_group_norm(x: torch.Tensor, valid: torch.Tensor, norm: nn.GroupNorm) -> torch.Tensor:
    """GroupNorm of x [N, C, H, W] with statistics over the pixels where ``valid`` [N, H, W];
    samples without a valid pixel use the plain statistics."""
    n, c, h, w = x.shape
    groups = norm.num_groups
    grouped = x.reshape(n, groups, c // groups, h * w)
    mask = valid.reshape(n, 1, 1, h * w).to(x.dtype)
    count = mask.sum(dim=(2, 3), keepdim=True) * (c // groups)
    safe = count.clamp(min=1)
    mean = (grouped * mask).sum(dim=(2, 3), keepdim=True) / safe
    var = ((grouped - mean).square() * mask).sum(dim=(2, 3), keepdim=True) / safe
    plain_mean = grouped.mean(dim=(2, 3), keepdim=True)
    plain_var = grouped.var(dim=(2, 3), keepdim=True, unbiased=False)
    has_valid = count > 0
    mean = torch.where(has_valid, mean, plain_mean)
    var = torch.where(has_valid, var, plain_var)
    out = ((grouped - mean) / torch.sqrt(var + norm.eps)).reshape(n, c, h, w)
    if norm.affine:
        out = out * norm.weight[None, :, None, None] + norm.bias[None, :, None, None]
    return out


#: ridge weight of the decoder fit, per pixel, on hidden activations of unit variance
#: (GroupNorm). Plain least squares puts weight norms of 10^3-10^4 on nearly collinear
#: hidden channels; the fine-tuning then diverges within a few steps (docs/results.md).
LSTSQ_RIDGE = 0.1


def default_groups(reduced_channels: int) -> int:
    """GroupNorm groups used when none are given: gcd(C_r, 4) (4 groups at C_r = 16)."""
    return math.gcd(reduced_channels, 4)


class ReVQomCodec(nn.Module):
    """The paper's codec (protocol table), one instance shared by all agents.

    Sender: ``F_r = GroupNorm(Conv1x1(F))`` (C -> C_r), then n_q-stage RVQ.
    Receiver: ``z_q = sum of codewords``; ``z'_q = ReLU(Conv1x1(z_q))`` (post-affine,
    C_r -> C_r); ``F_hat = ReLU(Conv1x1(GroupNorm(z'_q)))`` (C_r -> C).

    Args:
        channels: C, channels of the BEV features (256 in OpenCOOD's PointPillars).
        reduction: channel reduction ratio C_rr; C_r = C / C_rr must be an integer.
        codebook_size: K per stage (a power of two, for the bitstream).
        num_stages: n_q.
        ema_alpha: weight of the new value in the codebook EMA (paper: 0.8; ``decay = 1 - alpha``).
        commit_weight: beta of the commitment loss ``beta * mean((sg[z_q] - z)^2)``.
        ortho_weight: lambda of ``lambda * ||W_e W_e^T - I_{C_r}||_F^2`` on the encoder conv.
        recon_weight: weight of the feature reconstruction loss
            ``w * ||F_hat - sg[F]||^2 / ||sg[F]||^2`` (relative squared error over the
            batch); not in the paper, 0 gives the paper's losses. It keeps the decoded
            features close to the raw ones, so the fusion and head of a model fine-tuned
            from raw features receive what they were trained on (docs/results.md, K=64,
            100 fine-tuning steps: with a plain least-squares ``lstsq_init`` AP@0.5
            0.11-0.12 against 0.06 without; with the ridge fit used now, no measurable
            difference).
        groups: GroupNorm groups for the two C_r-channel norms (default :func:`default_groups`).
        lstsq_init: on the first training batch (the one the codebooks are k-means
            initialised on), set the decoder's output conv (C_r -> C, weight and bias) to
            the ridge-regularised least-squares fit (:data:`LSTSQ_RIDGE`) of the input
            features from the decoder's hidden activations, so the codec starts by
            reconstructing the features at their own scale. Without it a codec inserted
            into a trained model outputs features ~100x smaller than the raw ones the
            fusion and head were trained on. None (default): on when ``kmeans_init`` is;
            True needs ``kmeans_init``. Not in the paper.
        **quantizer_options: passed to :class:`ResidualVQ` (``kmeans_init``,
            ``kmeans_iters``, ``dead_code_threshold``, ``eps``, ``sync_distributed``,
            ``quantizer_dropout``, ``dropout_min_stages``).

    Entropy tables (``entropy_tables``, set by :meth:`fit_entropy_tables` or
    :meth:`import_codebooks`) are a plain attribute, not a buffer, so state dicts and
    checkpoints are unchanged; with tables the codec's fingerprint covers them too.
    """

    def __init__(
        self,
        channels: int = 256,
        reduction: int = 16,
        codebook_size: int = 64,
        num_stages: int = 3,
        ema_alpha: float = 0.8,
        commit_weight: float = 0.05,
        ortho_weight: float = 1e-4,
        recon_weight: float = 1.0,
        groups: int | None = None,
        lstsq_init: bool | None = None,
        **quantizer_options: object,
    ) -> None:
        super().__init__()
        if channels < 1 or reduction < 1 or channels % reduction:
            raise ValueError(f"reduction ({reduction}) must divide channels ({channels})")
        bits_for_codebook_size(codebook_size)
        reduced = channels // reduction
        groups = default_groups(reduced) if groups is None else groups
        if groups < 1 or reduced % groups:
            raise ValueError(f"groups ({groups}) must divide the reduced channels C_r = {reduced}")
        if commit_weight < 0 or ortho_weight < 0 or recon_weight < 0:
            raise ValueError("commit_weight, ortho_weight and recon_weight must be >= 0")
        kmeans_init = bool(quantizer_options.get("kmeans_init", True))
        if lstsq_init and not kmeans_init:
            raise ValueError("lstsq_init runs on the k-means batch: it needs kmeans_init=True")
        self.lstsq_init = kmeans_init if lstsq_init is None else lstsq_init
        self.channels = channels
        self.reduced_channels = reduced
        self.commit_weight = commit_weight
        self.ortho_weight = ortho_weight
        self.recon_weight = recon_weight
        self.encoder = nn.Sequential(nn.Conv2d(channels, reduced, 1), nn.GroupNorm(groups, reduced))
        self.quantizer = ResidualVQ(
            reduced, codebook_size=codebook_size, num_stages=num_stages, ema_alpha=ema_alpha,
            **quantizer_options,  # type: ignore[arg-type]
        )
        self.decoder = nn.Sequential(
            nn.Conv2d(reduced, reduced, 1),
            nn.ReLU(inplace=True),
            nn.GroupNorm(groups, reduced),
            nn.Conv2d(reduced, channels, 1),
            nn.ReLU(inplace=True),
        )
        self.entropy_tables: EntropyTables | None = None

    @property
    def bits_per_pixel(self) -> float:
        """``n_q * log2(K)`` bits per pixel per agent (fixed-rate)."""
        return self.quantizer.bits_per_pixel

    @property
    def compression_ratio(self) -> float:
        """Raw fp32 features (32 * C bits per pixel) over the fixed-rate index cost."""
        return 32.0 * self.channels / self.bits_per_pixel

    def _check_features(self, features: torch.Tensor) -> None:
        if features.dim() != 4 or features.shape[1] != self.channels:
            raise ValueError(
                f"expected features of shape [N, {self.channels}, H, W], got {tuple(features.shape)}"
            )

    def ortho_loss(self) -> torch.Tensor:
        """Unweighted ``||W_e W_e^T - I||_F^2`` of the encoder's [C_r, C] weight."""
        weight = self.encoder[0].weight.flatten(1)
        gram = weight @ weight.t()
        eye = torch.eye(self.reduced_channels, device=weight.device, dtype=weight.dtype)
        return (gram - eye).square().sum()

    @torch.no_grad()
    def fit_output_layer(self, z_q: torch.Tensor, features: torch.Tensor) -> float:
        """Ridge least-squares fit of the decoder's last conv so that ``decoder(z_q)`` ~ ``features``.

        Minimises ``||H W + b - F||^2 + LSTSQ_RIDGE * M * ||W||^2`` over the M pixels of
        the batch (H: hidden activations after the decoder's GroupNorm; b not penalised).

        Args:
            z_q: [N, C_r, H, W] quantized codes' sum; features: [N, C, H, W] the target.

        Returns:
            The relative squared error of the fitted decoder on this batch. Under
            ``torch.distributed`` rank 0's fit is broadcast, so all ranks agree.
        """
        conv_out = self.decoder[3]
        hidden = self.decoder[:3](z_q).permute(0, 2, 3, 1).reshape(-1, self.reduced_channels)
        target = features.detach().permute(0, 2, 3, 1).reshape(-1, self.channels)
        design = torch.cat([hidden, torch.ones_like(hidden[:, :1])], dim=1).double().cpu()
        gram = design.t() @ design
        penalty = LSTSQ_RIDGE * design.shape[0] * torch.eye(gram.shape[0], dtype=gram.dtype)
        penalty[-1, -1] = 0.0  # the bias is not penalised
        solution = torch.linalg.solve(gram + penalty, design.t() @ target.double().cpu()).to(conv_out.weight)
        conv_out.weight.copy_(solution[:-1].t().reshape_as(conv_out.weight))
        conv_out.bias.copy_(solution[-1])
        self.quantizer.broadcast_from_rank0(conv_out.weight, conv_out.bias)
        return float(self.reconstruction_error(self.decoder(z_q), features))

    @staticmethod
    def reconstruction_error(decoded: torch.Tensor, features: torch.Tensor) -> torch.Tensor:
        """Relative squared error ``||decoded - sg[F]||^2 / ||sg[F]||^2`` of two [N, C, H, W]
        maps (a scalar; 1 means as far off as an all-zero output)."""
        target = features.detach()
        return (decoded - target).square().sum() / target.square().sum().clamp(min=1e-12)

    def forward(self, features: torch.Tensor) -> CodecOutput:
        """Encode, quantize (EMA update in training) and decode; [N, C, H, W] -> same shape."""
        self._check_features(features)
        first_batch = self.training and self.lstsq_init and not bool(self.quantizer.initialized)
        quantized = self.quantizer(self.encoder(features))
        if first_batch:
            self.fit_output_layer(quantized.quantized.detach(), features)
        losses = {
            "commit": self.commit_weight * quantized.commit_loss,
            "ortho": self.ortho_weight * self.ortho_loss(),
        }
        decoded = self.decoder(quantized.quantized)
        if self.recon_weight > 0:
            losses["recon"] = self.recon_weight * self.reconstruction_error(decoded, features)
        active = quantized.active_stages or self.quantizer.num_stages
        return CodecOutput(
            features=decoded,
            indices=quantized.indices,
            losses=losses,
            bits_per_pixel=self.bits_per_pixel * active / self.quantizer.num_stages,
        )

    # ------------------------------------------------------------------ inference API
    @torch.no_grad()
    def encode(self, features: torch.Tensor, num_stages: int | None = None) -> torch.Tensor:
        """[N, C, H, W] features -> [N, s, H, W] int64 codes of the first ``s = num_stages``
        stages (default all n_q); no EMA update."""
        self._check_features(features)
        return self.quantizer.encode(self.encoder(features), num_stages)

    @torch.no_grad()
    def decode(self, indices: torch.Tensor) -> torch.Tensor:
        """[N, s, H, W] codes of the first ``s <= n_q`` stages -> [N, C, H, W] features."""
        z_q = self.quantizer.decode(indices.to(self.quantizer.codebooks.device))
        return self.decoder(z_q.to(self.decoder[0].weight.dtype))

    @torch.no_grad()
    def decode_partial(self, indices: torch.Tensor, stage_counts: torch.Tensor) -> torch.Tensor:
        """Codes with a per-pixel number of received stages -> features.

        The decoder's GroupNorm normalizes over the whole map, so pixels that did not
        arrive would shift every other pixel's output. Where some pixels of an agent have
        ``stage_counts == 0``, that GroupNorm's statistics are computed over the received
        pixels only, so the output at received pixels does not depend on what stands at
        the missing ones (it approximates the full-map decode; it is exactly
        :meth:`decode` when every pixel arrived with the same stage count).

        Args:
            indices: [N, s, H, W] (entries beyond a pixel's count are ignored, may be -1).
            stage_counts: [N, H, W]; 0 marks a pixel with nothing received: its output is
                meaningless, replace it (see
                :func:`~revqom_plugin.codec.resilience.fallback_invalid`).
        """
        z_q = self.quantizer.decode_partial(indices, stage_counts).to(self.decoder[0].weight.dtype)
        valid = stage_counts.to(z_q.device) > 0
        if bool(valid.all()):
            return self.decoder(z_q)
        conv_in, relu_in, norm, conv_out, relu_out = self.decoder
        hidden = relu_in(conv_in(z_q))
        return relu_out(conv_out(_masked_group_norm(hidden, valid, norm)))

    # ------------------------------------------------------------------ codebook set
    def codebook_set(self) -> CodebookSet:
        """The current codebooks and entropy tables as a :class:`CodebookSet` (numpy).

        Cached until the codebooks change in place (EMA step, ``load_state_dict``,
        ``import_codebooks``) or the tables are replaced.
        """
        codebooks = self.quantizer.codebooks
        key = (codebooks.data_ptr(), codebooks._version, id(self.entropy_tables))
        cached = self.__dict__.get("_codebook_set_cache")
        if cached is not None and cached[0] == key and cached[1].tables is self.entropy_tables:
            return cached[1]
        code_set = CodebookSet(codebooks.detach().cpu().numpy(), self.entropy_tables)
        self.__dict__["_codebook_set_cache"] = (key, code_set)
        return code_set

    def fingerprint(self) -> bytes:
        """16-byte identity of the current codebooks, and of the entropy tables when the
        codec has some (see :func:`codebook_set_fingerprint`; without tables this is the
        version-1 :func:`codebook_fingerprint`)."""
        return self.codebook_set().fingerprint

    def fit_entropy_tables(self, data: object, smoothing: float = 0.5, context: bool = False, **options: object) -> EntropyTables:
        """Learn entropy tables from code usage and attach them (see :func:`fit_tables`).

        ``data``: index maps ([N, n_q, H, W] tensors, e.g. ``codec.encode(features)``, or an
        iterable of them) or usage counts [n_q, K] (e.g. ``quantizer.ema_counts``).
        """
        quantizer = self.quantizer
        self.entropy_tables = fit_tables(
            data, quantizer.codebook_size, quantizer.num_stages, smoothing, context=context, **options  # type: ignore[arg-type]
        )
        return self.entropy_tables

    # ------------------------------------------------------------------ messages
    @torch.no_grad()
    def compress(self, features: torch.Tensor, **options: object) -> list[bytes]:
        """One wire message per agent: [N, C, H, W] -> N byte strings.

        Without options: format version 1 (fixed-rate, all stages), as before. With any of
        ``coding`` (``"fixed"``, ``"entropy"``, ``"context"``, ``"auto"``), ``num_stages``,
        ``max_bytes`` (per message: the largest stage prefix that fits), ``frame_id``,
        ``agent_ids``: format version 2 (see :meth:`messages_from_indices`).
        """
        num_stages = options.get("num_stages")
        if options.get("max_bytes") is None:
            return self.messages_from_indices(self.encode(features, num_stages), **options)  # type: ignore[arg-type]
        return self.messages_from_indices(self.encode(features), **options)  # type: ignore[arg-type]

    def messages_from_indices(
        self,
        indices: torch.Tensor,
        *,
        coding: str | None = None,
        num_stages: int | None = None,
        max_bytes: int | None = None,
        frame_id: int = 0,
        agent_ids: Sequence[int] | None = None,
    ) -> list[bytes]:
        """Serialize [N, s, H, W] codes made by this codec: one message per agent.

        All defaults: version 1 (needs all n_q stages). Otherwise version 2 with
        ``coding`` (default ``"auto"``: the smallest of fixed-rate, order-0 and context
        coding that the tables allow), the first ``num_stages`` stages, or under
        ``max_bytes`` the largest prefix that fits (``BudgetExceededError`` if none).
        """
        array = indices.cpu().numpy()
        if coding is None and num_stages is None and max_bytes is None and frame_id == 0 and agent_ids is None:
            fingerprint = self.fingerprint()
            return [
                encode_message(Message(self.quantizer.codebook_size, self.reduced_channels, fingerprint, agent))
                for agent in array
            ]
        code_set = self.codebook_set()
        ids = list(range(len(array))) if agent_ids is None else list(agent_ids)
        if len(ids) != len(array):
            raise ValueError(f"{len(ids)} agent ids for {len(array)} agents")
        return [
            encode_frame(agent, code_set, coding=coding or "auto", num_stages=num_stages, max_bytes=max_bytes,
                         frame_id=frame_id, agent_id=agent_id)
            for agent, agent_id in zip(array, ids)
        ]

    @torch.no_grad()
    def compress_tiles(self, features: torch.Tensor, *, frame_id: int = 0, agent_ids: Sequence[int] | None = None,
                       **options: object) -> list[list[bytes]]:
        """Tiled packets per agent (see :func:`~revqom_plugin.bitstream.encode_tiles` for
        ``tile_size``, ``coding``, ``num_stages``, ``stages_per_packet``, ``max_bytes``)."""
        array = self.encode(features).cpu().numpy()
        code_set = self.codebook_set()
        ids = list(range(len(array))) if agent_ids is None else list(agent_ids)
        if len(ids) != len(array):
            raise ValueError(f"{len(ids)} agent ids for {len(array)} agents")
        return [
            encode_tiles(agent, code_set, frame_id=frame_id, agent_id=agent_id, **options)  # type: ignore[arg-type]
            for agent, agent_id in zip(array, ids)
        ]

    def parse(self, data: bytes, codebooks: object | None = None) -> Message | MessageV2:
        """Decode and check one message (version 1 or 2) against this codec's codebooks
        (or ``codebooks``: a set or a registry).

        Raises:
            MessageError: malformed message (see :func:`decode_message`).
            CodebookMismatchError: made with other codebooks (or other entropy tables).
            InconsistentMessageError: K, n_q or dim differ from this codec.
        """
        return decode_message(data, codebooks=self.codebook_set() if codebooks is None else codebooks)

    @torch.no_grad()
    def decompress(self, messages: Sequence[bytes]) -> torch.Tensor:
        """Messages of one frame (same H x W) -> [N, C, H, W] features, decoded as one batch.

        Version 2 messages may carry a stage prefix (fewer stages than n_q); they must
        start at stage 0 and cover the whole map (tiles go to :meth:`decompress_tiles`).
        """
        if not messages:
            raise MessageError("no messages to decompress")
        code_set = self.codebook_set()
        parsed = [self.parse(data, code_set) for data in messages]
        sizes = {(m.height, m.width) for m in parsed}
        if len(sizes) != 1:
            raise InconsistentMessageError(f"messages of one batch have different H x W: {sorted(sizes)}")
        for message in parsed:
            if isinstance(message, MessageV2) and (message.tiled or message.stage_start != 0):
                raise InconsistentMessageError("a tile or a message without stage 0 needs decompress_tiles")
        stages = [m.indices.shape[0] for m in parsed]
        if len(set(stages)) == 1:
            return self.decode(torch.from_numpy(np.stack([m.indices for m in parsed])))
        height, width = parsed[0].indices.shape[1:]
        padded = np.full((len(parsed), self.quantizer.num_stages, height, width), -1, dtype=np.int64)
        counts = np.zeros((len(parsed), height, width), dtype=np.int64)
        for i, message in enumerate(parsed):
            padded[i, : message.indices.shape[0]] = message.indices
            counts[i] = message.indices.shape[0]
        return self.decode_partial(torch.from_numpy(padded), torch.from_numpy(counts))

    def tile_assembler(self, height: int, width: int, **options: object) -> TileAssembler:
        """A :class:`TileAssembler` for this codec's codebook set."""
        return TileAssembler(self.codebook_set(), height, width, **options)  # type: ignore[arg-type]

    @torch.no_grad()
    def decode_assembly(self, assembly: Assembly) -> tuple[torch.Tensor, torch.Tensor]:
        """(features [1, C, H, W], valid [1, H, W] bool) of an assembled frame. Invalid
        pixels hold the decoder's output for a zero vector; replace them with
        :func:`~revqom_plugin.codec.resilience.fallback_invalid`."""
        indices = torch.from_numpy(assembly.indices)[None]
        counts = torch.from_numpy(assembly.stage_counts)[None]
        if indices.shape[1] == 0:  # nothing arrived and the stage count is unknown
            indices = torch.zeros(1, 1, *counts.shape[1:], dtype=torch.long)
        return self.decode_partial(indices, counts), torch.from_numpy(assembly.valid)[None]

    @torch.no_grad()
    def decompress_tiles(self, packets: Sequence[bytes], height: int, width: int,
                         **options: object) -> tuple[torch.Tensor, torch.Tensor, Assembly]:
        """Whatever tiles of one agent's frame arrived -> (features [1, C, H, W], valid
        [1, H, W], the :class:`Assembly`). Bad packets are counted, never raised."""
        assembler = self.tile_assembler(height, width, **options)
        for data in packets:
            assembler.add(data)
        assembly = assembler.result()
        features, valid = self.decode_assembly(assembly)
        return features, valid, assembly

    # ------------------------------------------------------------------ deployment
    def export_codebooks(self, path: str, metadata: dict[str, str] | None = None) -> bytes:
        """Write the codebooks (and entropy tables, if any) to a safetensors file; returns
        the fingerprint."""
        return save_codebooks(path, self.codebook_set(), metadata)

    def import_codebooks(self, path: str) -> bytes:
        """Load codebooks (and tables) exported by :meth:`export_codebooks`; returns the fingerprint."""
        loaded = load_codebooks(path)
        self.quantizer.load_codebooks_(torch.from_numpy(loaded.codebooks))
        self.entropy_tables = loaded.tables
        return loaded.fingerprint
