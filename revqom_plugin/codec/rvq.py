"""Multi-stage residual vector quantization with EMA codebooks (ReVQom's quantizer)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.distributed as dist
import torch.nn.functional as F
from torch import nn

from .kmeans import kmeans
from .nearest import nearest_codeword, sample_by_weight


@dataclass
class QuantizerOutput:
    """What :meth:`ResidualVQ.forward` returns.

    Attributes:
        quantized: [N, D, H, W] straight-through quantized tensor: its value is exactly
            ``decode(indices)``, its gradient w.r.t. the input is the identity.
        indices: [N, n_q, H, W] int64 code indices.
        commit_loss: scalar, unweighted ``mean((sg[z_q] - z)^2)``.
    """

    quantized: torch.Tensor
    indices: torch.Tensor
    commit_loss: torch.Tensor


def _distributed_world_size() -> int:
    if dist.is_available() and dist.is_initialized():
        return dist.get_world_size()
    return 1


class ResidualVQ(nn.Module):
    """Greedy residual VQ: stage ``i`` quantizes what stages ``0..i-1`` left over.

    Args:
        dim: D (the paper's C_r), channels of the vectors being quantized.
        codebook_size: K, codes per stage (>= 2). The bitstream needs a power of two.
        num_stages: n_q (>= 1); a pixel costs ``n_q * log2(K)`` bits fixed-rate.
        ema_alpha: the paper's alpha, the weight of the NEW batch statistics in the EMA
            (``e <- (1 - alpha) e + alpha r``). Libraries such as vector-quantize-pytorch
            and EnCodec call the weight of the OLD value ``decay``: ``decay = 1 - alpha``,
            so the paper's alpha = 0.8 is ``decay = 0.2`` there.
        eps: Laplace smoothing of the EMA counts.
        kmeans_init: initialise each stage's codebook by k-means on the first training
            batch (stage by stage on the running residual).
        kmeans_iters: Lloyd iterations for that initialisation.
        dead_code_threshold: a code is dead when its EMA count, which estimates how many
            vectors of one training batch (all ranks together) it receives, falls below
            this value. Dead codes are re-seeded on residuals drawn with probability
            proportional to their quantization error, so they land on poorly coded
            (foreground) pixels, not on the 96-98 % background. 0 disables revival.
        sync_distributed: all-reduce EMA statistics and broadcast k-means and revival
            choices from rank 0 when ``torch.distributed`` is initialised, so codebooks
            stay bit-identical on every rank.

    Buffers:
        codebooks: [n_q, K, D] float32, the codewords.
        ema_counts: [n_q, K] EMA of hits per code per batch.
        ema_sums: [n_q, K, D] EMA of the sum of vectors assigned to each code.
        initialized: bool scalar, False until k-means ran (or when ``kmeans_init=False``).
    """

    codebooks: torch.Tensor
    ema_counts: torch.Tensor
    ema_sums: torch.Tensor
    initialized: torch.Tensor

    def __init__(
        self,
        dim: int,
        codebook_size: int = 64,
        num_stages: int = 3,
        ema_alpha: float = 0.8,
        eps: float = 1e-5,
        kmeans_init: bool = True,
        kmeans_iters: int = 10,
        dead_code_threshold: float = 1.0,
        sync_distributed: bool = True,
    ) -> None:
        super().__init__()
        if dim < 1:
            raise ValueError(f"dim must be >= 1, got {dim}")
        if codebook_size < 2:
            raise ValueError(f"codebook_size must be >= 2, got {codebook_size}")
        if num_stages < 1:
            raise ValueError(f"num_stages must be >= 1, got {num_stages}")
        if not 0.0 < ema_alpha <= 1.0:
            raise ValueError(f"ema_alpha must be in (0, 1], got {ema_alpha}")
        if dead_code_threshold < 0:
            raise ValueError(f"dead_code_threshold must be >= 0, got {dead_code_threshold}")
        self.dim = dim
        self.codebook_size = codebook_size
        self.num_stages = num_stages
        self.ema_alpha = ema_alpha
        self.eps = eps
        self.kmeans_init = kmeans_init
        self.kmeans_iters = kmeans_iters
        self.dead_code_threshold = dead_code_threshold
        self.sync_distributed = sync_distributed
        codebooks = torch.randn(num_stages, codebook_size, dim)
        self.register_buffer("codebooks", codebooks)
        self.register_buffer("ema_counts", torch.ones(num_stages, codebook_size))
        self.register_buffer("ema_sums", codebooks.clone())
        self.register_buffer("initialized", torch.tensor(not kmeans_init))

    @property
    def decay(self) -> float:
        """The EMA ``decay`` in the libraries' convention (weight of the old value)."""
        return 1.0 - self.ema_alpha

    @property
    def bits_per_pixel(self) -> float:
        """Fixed-rate cost of one pixel: ``n_q * log2(K)`` bits."""
        return self.num_stages * math.log2(self.codebook_size)

    def extra_repr(self) -> str:
        return (
            f"dim={self.dim}, codebook_size={self.codebook_size}, num_stages={self.num_stages}, "
            f"ema_alpha={self.ema_alpha}, dead_code_threshold={self.dead_code_threshold}"
        )

    # ----------------------------------------------------------------- layout helpers
    def _flatten(self, z: torch.Tensor) -> torch.Tensor:
        """[N, D, H, W] -> fresh fp32 [N*H*W, D] (one copy, safe to modify in place).

        Raises ``ValueError`` on NaN or infinite values (max and min propagate both).
        """
        n, _, h, w = z.shape
        flat = torch.empty(n, h, w, self.dim, dtype=torch.float32, device=z.device)
        flat.copy_(z.detach().permute(0, 2, 3, 1))
        flat = flat.view(-1, self.dim)
        if flat.numel() and not (bool(torch.isfinite(flat.amax())) and bool(torch.isfinite(flat.amin()))):
            raise ValueError("input to the quantizer contains NaN or infinite values")
        return flat

    def _indices_layout(self, flat_indices: torch.Tensor, n: int, h: int, w: int) -> torch.Tensor:
        """[n_q, N*H*W] -> [N, n_q, H, W] contiguous."""
        return flat_indices.view(self.num_stages, n, h, w).permute(1, 0, 2, 3).contiguous()

    def _lookup_sum(self, flat_indices: torch.Tensor) -> torch.Tensor:
        """Sum of looked-up codewords, stage 0 first: [n_q, M] -> [M, D] fp32."""
        total = torch.zeros(flat_indices.shape[1], self.dim, device=self.codebooks.device)
        for stage in range(self.num_stages):
            total += F.embedding(flat_indices[stage], self.codebooks[stage])
        return total

    # -------------------------------------------------------------------- inference
    @torch.no_grad()
    def encode(self, z: torch.Tensor) -> torch.Tensor:
        """Greedy nearest-codeword search on the running residual.

        Keeps one residual buffer (updated in place), never an N x K one-hot.

        Args:
            z: [N, D, H, W] (any float dtype; distances are fp32).

        Returns:
            [N, n_q, H, W] int64 indices.
        """
        n, _, h, w = self._check_shape(z)
        with torch.autocast(device_type=z.device.type, enabled=False):
            residual = self._flatten(z)
            indices = torch.empty(n, self.num_stages, h * w, dtype=torch.long, device=z.device)
            for stage in range(self.num_stages):
                codebook = self.codebooks[stage]
                stage_indices = nearest_codeword(residual, codebook)
                indices[:, stage] = stage_indices.view(n, h * w)
                if stage + 1 < self.num_stages:
                    residual -= F.embedding(stage_indices, codebook)
        return indices.view(n, self.num_stages, h, w)

    @torch.no_grad()
    def decode(self, indices: torch.Tensor) -> torch.Tensor:
        """Sum of the looked-up codewords.

        Args:
            indices: [N, n_q, H, W] integer codes in ``[0, K)``.

        Returns:
            [N, D, H, W] float32.
        """
        if indices.dim() != 4 or indices.shape[1] != self.num_stages:
            raise ValueError(
                f"expected indices of shape [N, {self.num_stages}, H, W], got {tuple(indices.shape)}"
            )
        if indices.dtype.is_floating_point or indices.dtype == torch.bool:
            raise ValueError(f"indices must be an integer tensor, got {indices.dtype}")
        if indices.numel() and (int(indices.min()) < 0 or int(indices.max()) >= self.codebook_size):
            raise ValueError(f"indices out of range [0, {self.codebook_size})")
        n, _, h, w = indices.shape
        flat = indices.long().permute(1, 0, 2, 3).reshape(self.num_stages, -1)
        return self._lookup_sum(flat).view(n, h, w, self.dim).permute(0, 3, 1, 2)

    def _check_shape(self, z: torch.Tensor) -> tuple[int, int, int, int]:
        if z.dim() != 4 or z.shape[1] != self.dim:
            raise ValueError(f"expected a [N, {self.dim}, H, W] tensor, got shape {tuple(z.shape)}")
        if not z.dtype.is_floating_point:
            raise ValueError(f"expected a floating-point tensor, got {z.dtype}")
        return tuple(z.shape)  # type: ignore[return-value]

    # --------------------------------------------------------------------- training
    def forward(self, z: torch.Tensor) -> QuantizerOutput:
        """Quantize ``z`` [N, D, H, W]; in training mode also update the codebooks by EMA.

        The quantization runs on a detached fp32 copy (no graph through the stages, so
        every stage sees a detached residual); the output is straight-through.
        """
        n, _, h, w = self._check_shape(z)
        with torch.autocast(device_type=z.device.type, enabled=False):
            flat = self._flatten(z)
            if self.training and not bool(self.initialized):
                self._kmeans_init(flat)
            flat_indices, quantized_flat, residuals = self._quantize_for_training(flat)
            if self.training:
                self._ema_update(flat_indices, residuals)
                self._revive_dead_codes(residuals)
        quantized = quantized_flat.view(n, h, w, self.dim).permute(0, 3, 1, 2).to(z.dtype)
        commit_loss = F.mse_loss(z, quantized.detach())
        # z - z.detach() is exactly zero, so the value equals decode(indices) bit for bit.
        straight_through = quantized + (z - z.detach())
        return QuantizerOutput(straight_through, self._indices_layout(flat_indices, n, h, w), commit_loss)

    @torch.no_grad()
    def _quantize_for_training(
        self, flat: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, list[torch.Tensor]]:
        """Greedy RVQ keeping every residual.

        Returns:
            indices [n_q, M]; the quantized sum [M, D], accumulated exactly as
            :meth:`_lookup_sum` does; residuals, n_q + 1 tensors [M, D]: the input of
            each stage, then what the last stage left.
        """
        indices = torch.empty(self.num_stages, flat.shape[0], dtype=torch.long, device=flat.device)
        total = torch.zeros_like(flat)
        residuals = [flat]
        for stage in range(self.num_stages):
            codebook = self.codebooks[stage]
            indices[stage] = nearest_codeword(residuals[-1], codebook)
            codewords = F.embedding(indices[stage], codebook)
            total += codewords
            residuals.append(residuals[-1] - codewords)
        return indices, total, residuals

    @torch.no_grad()
    def _kmeans_init(self, flat: torch.Tensor) -> None:
        residual = flat
        for stage in range(self.num_stages):
            centroids, sizes = kmeans(residual, self.codebook_size, self.kmeans_iters)
            self.codebooks[stage] = centroids
            self.ema_counts[stage] = sizes
            self.ema_sums[stage] = centroids * sizes[:, None]
            residual = residual - F.embedding(nearest_codeword(residual, centroids), centroids)
        self._broadcast_from_rank0(self.codebooks, self.ema_counts, self.ema_sums)
        self.initialized.fill_(True)

    @torch.no_grad()
    def _ema_update(self, flat_indices: torch.Tensor, residuals: list[torch.Tensor]) -> None:
        hits = torch.zeros_like(self.ema_counts)
        sums = torch.zeros_like(self.ema_sums)
        for stage in range(self.num_stages):
            hits[stage] = torch.bincount(flat_indices[stage], minlength=self.codebook_size).to(hits.dtype)
            sums[stage].index_add_(0, flat_indices[stage], residuals[stage])
        if self.sync_distributed and _distributed_world_size() > 1:
            dist.all_reduce(hits)
            dist.all_reduce(sums)
        self.ema_counts.lerp_(hits, self.ema_alpha)
        self.ema_sums.lerp_(sums, self.ema_alpha)
        self._refresh_codebooks()

    def _refresh_codebooks(self) -> None:
        """codebooks = ema_sums / Laplace-smoothed ema_counts."""
        total = self.ema_counts.sum(dim=1, keepdim=True)
        smoothed = (self.ema_counts + self.eps) / (total + self.codebook_size * self.eps) * total
        self.codebooks.copy_(self.ema_sums / smoothed.unsqueeze(-1))

    @torch.no_grad()
    def _revive_dead_codes(self, residuals: list[torch.Tensor]) -> None:
        if self.dead_code_threshold <= 0:
            return
        dead = self.ema_counts < self.dead_code_threshold
        if not bool(dead.any()):
            return
        for stage in range(self.num_stages):
            dead_codes = dead[stage].nonzero().flatten()
            if dead_codes.numel() == 0:
                continue
            error = residuals[stage + 1].square().sum(dim=1)
            chosen = sample_by_weight(error, dead_codes.numel())
            self.codebooks[stage, dead_codes] = residuals[stage][chosen]
        self._broadcast_from_rank0(self.codebooks)
        self.ema_counts[dead] = self.dead_code_threshold
        self.ema_sums[dead] = self.codebooks[dead] * self.dead_code_threshold

    def _broadcast_from_rank0(self, *tensors: torch.Tensor) -> None:
        if self.sync_distributed and _distributed_world_size() > 1:
            for tensor in tensors:
                dist.broadcast(tensor, src=0)

    # ------------------------------------------------------------------- deployment
    @torch.no_grad()
    def load_codebooks_(self, codebooks: torch.Tensor) -> None:
        """Replace the codewords (e.g. from an exported file) and reset the EMA state to match.

        Args:
            codebooks: [n_q, K, D] float tensor of this quantizer's exact shape.
        """
        expected = (self.num_stages, self.codebook_size, self.dim)
        if tuple(codebooks.shape) != expected:
            raise ValueError(f"codebooks of shape {tuple(codebooks.shape)} do not fit this quantizer {expected}")
        self.codebooks.copy_(codebooks)
        self.ema_counts.fill_(1.0)
        self.ema_sums.copy_(self.codebooks)
        self.initialized.fill_(True)
