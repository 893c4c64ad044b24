"""ReVQom: 1x1 bottleneck + residual VQ + channel expansion (the network; messages are in :mod:`.wire`)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import torch
from torch import nn

from ..bitstream import bits_for_codebook_size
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


#: the codec's two C_r-channel normalizations (``normalization``)
NORMALIZATIONS = ("group", "batch")


def default_groups(reduced_channels: int) -> int:
    """GroupNorm groups used when none are given: gcd(C_r, 4) (4 groups at C_r = 16)."""
    return math.gcd(reduced_channels, 4)


class ReVQomCodec(nn.Module):
    """The paper's codec (protocol table), one instance shared by all agents.

    Sender: ``F_r = GroupNorm(Conv1x1(F))`` (C -> C_r), then n_q-stage RVQ.
    Receiver: ``z_q = sum of codewords``; ``z'_q = ReLU(Conv(z_q))`` (post-affine,
    C_r -> C_r, 1x1 in the paper); ``F_hat = ReLU(Conv1x1(GroupNorm(z'_q)))`` (C_r -> C).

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
        normalization: the two C_r-channel norms (the sender's after its conv, the
            receiver's before its output conv): ``"group"``, the paper's GroupNorm, takes its
            statistics over each map, so a map's codes and reconstruction depend on that
            map's overall scale; ``"batch"``, BatchNorm2d, takes them over the training batch
            and uses running statistics in eval mode (a fixed per-channel affine), so each
            pixel is coded and decoded on its own scale. Not in the paper.
        decoder_kernel_size: kernel of the receiver's post-affine conv (odd; zero padding):
            1 is the paper's; 3 lets each pixel's reconstruction use its neighbours' codes.
            Receiver-side only: the messages and codebooks do not change.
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

    Messages, tiles, entropy tables and codebook files are the wire front end's,
    :class:`~revqom_plugin.codec.wire.CodecWire` (``CodecWire(codec)``): this module is
    the network only.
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
        normalization: str = "group",
        decoder_kernel_size: int = 1,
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
        if normalization not in NORMALIZATIONS:
            raise ValueError(f"normalization ({normalization!r}) must be one of {', '.join(NORMALIZATIONS)}")
        if decoder_kernel_size < 1 or decoder_kernel_size % 2 == 0:
            raise ValueError(f"decoder_kernel_size ({decoder_kernel_size}) must be an odd number >= 1")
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
        def norm() -> nn.Module:
            return nn.GroupNorm(groups, reduced) if normalization == "group" else nn.BatchNorm2d(reduced)

        self.encoder = nn.Sequential(nn.Conv2d(channels, reduced, 1), norm())
        self.quantizer = ResidualVQ(
            reduced, codebook_size=codebook_size, num_stages=num_stages, ema_alpha=ema_alpha,
            **quantizer_options,  # type: ignore[arg-type]
        )
        self.decoder = nn.Sequential(
            nn.Conv2d(reduced, reduced, decoder_kernel_size, padding=decoder_kernel_size // 2),
            nn.ReLU(inplace=True),
            norm(),
            nn.Conv2d(reduced, channels, 1),
            nn.ReLU(inplace=True),
        )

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
        decoded = self.decoder(quantized.quantized) if self.training else self.decode_maps(quantized.quantized)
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

    def decode_maps(self, z_q: torch.Tensor) -> torch.Tensor:
        """The decoder on each map of [N, C_r, H, W] on its own -> [N, C, H, W].

        A receiver's features then depend only on the codes of that map, not on which
        other maps share the batch: oneDNN picks its convolution kernels by batch size,
        and the same map decoded in batches of 1 and 3 differs by up to ~1e-5 (measured
        on an AMD EPYC). Used everywhere but in training, where the batch is one graph.
        """
        return torch.cat([self.decoder(z[None]) for z in z_q]) if len(z_q) else self.decoder(z_q)

    @torch.no_grad()
    def decode(self, indices: torch.Tensor) -> torch.Tensor:
        """[N, s, H, W] codes of the first ``s <= n_q`` stages -> [N, C, H, W] features (each map on its own)."""
        z_q = self.quantizer.decode(indices.to(self.quantizer.codebooks.device))
        return self.decode_maps(z_q.to(self.decoder[0].weight.dtype))

    @torch.no_grad()
    def decode_partial(self, indices: torch.Tensor, stage_counts: torch.Tensor) -> torch.Tensor:
        """Codes with a per-pixel number of received stages -> features.

        The decoder's GroupNorm normalizes over the whole map, so pixels that did not
        arrive would shift every other pixel's output. Where some pixels of an agent have
        ``stage_counts == 0``, that agent's GroupNorm statistics are computed over the
        received pixels only and the missing pixels enter the post-affine conv as zero
        vectors (a decoder kernel wider than 1 sees them beside received ones), so the
        output at received pixels does not depend on what stands at the missing ones (it
        approximates the full-map decode); with ``normalization="batch"`` (eval mode) no
        statistics of the map enter at all. Each map is decoded on its own
        (:meth:`decode_maps`); a map whose every pixel arrived is decoded exactly as
        :meth:`decode` decodes it (bit for bit with the same stage count everywhere),
        however its codes arrived.

        Args:
            indices: [N, s, H, W] (entries beyond a pixel's count are ignored, may be -1).
            stage_counts: [N, H, W]; 0 marks a pixel with nothing received: its output is
                meaningless, replace it (see
                :func:`~revqom_plugin.codec.resilience.fallback_invalid`).
        """
        z_q = self.quantizer.decode_partial(indices, stage_counts).to(self.decoder[0].weight.dtype)
        valid = stage_counts.to(z_q.device) > 0
        return torch.cat([self._decode_received(z[None], v[None]) for z, v in zip(z_q, valid)])

    def _decode_received(self, z_q: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
        """One map [1, C_r, H, W] whose pixels ``valid`` [1, H, W] arrived -> [1, C, H, W]."""
        if bool(valid.all()) or not isinstance(self.decoder[2], nn.GroupNorm):
            return self.decoder(z_q)
        conv_in, relu_in, norm, conv_out, relu_out = self.decoder
        hidden = relu_in(conv_in(z_q))
        return relu_out(conv_out(_masked_group_norm(hidden, valid, norm)))
