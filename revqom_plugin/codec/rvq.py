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
        active_stages: stages summed into ``quantized`` (``n_q``, or fewer for a batch
            trained with quantizer dropout). ``indices`` always holds all ``n_q`` stages.
    """

    quantized: torch.Tensor
    indices: torch.Tensor
    commit_loss: torch.Tensor
    active_stages: int = 0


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
            (foreground) pixels, not on the 96-98 % background; only residuals with a
            non-zero error are candidates, so a batch coded exactly revives nothing.
            0 disables revival.
        sync_distributed: all-reduce EMA statistics and broadcast k-means and revival
            choices from rank 0 when ``torch.distributed`` is initialised, so codebooks
            stay bit-identical on every rank.
        quantizer_dropout: probability that a training batch uses only a random prefix
            of the stages (SoundStream / EnCodec): ``n`` drawn uniformly in
            ``dropout_min_stages..n_q``; the output sums stages ``0..n-1``, and only those
            stages get EMA updates and revivals. Every prefix then decodes to a usable
            feature (variable bitrate from one model). 0 (default) disables it. Under
            ``torch.distributed`` rank 0's draw is broadcast, so all ranks agree.
        dropout_min_stages: the smallest prefix drawn by quantizer dropout (default 1).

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
        quantizer_dropout: float = 0.0,
        dropout_min_stages: int = 1,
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
        if not 0.0 <= quantizer_dropout <= 1.0:
            raise ValueError(f"quantizer_dropout must be in [0, 1], got {quantizer_dropout}")
        if not 1 <= dropout_min_stages <= num_stages:
            raise ValueError(f"dropout_min_stages must be in 1..{num_stages}, got {dropout_min_stages}")
        self.dim = dim
        self.codebook_size = codebook_size
        self.num_stages = num_stages
        self.ema_alpha = ema_alpha
        self.eps = eps
        self.kmeans_init = kmeans_init
        self.kmeans_iters = kmeans_iters
        self.dead_code_threshold = dead_code_threshold
        self.sync_distributed = sync_distributed
        self.quantizer_dropout = quantizer_dropout
        self.dropout_min_stages = dropout_min_stages
        self.last_active_stages = num_stages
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
            + (f", quantizer_dropout={self.quantizer_dropout}" if self.quantizer_dropout else "")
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
        """Sum of looked-up codewords, stage 0 first: [s, M] (s <= n_q) -> [M, D] fp32."""
        total = torch.zeros(flat_indices.shape[1], self.dim, device=self.codebooks.device)
        for stage in range(flat_indices.shape[0]):
            total += F.embedding(flat_indices[stage], self.codebooks[stage])
        return total

    # -------------------------------------------------------------------- inference
    @torch.no_grad()
    def encode(self, z: torch.Tensor, num_stages: int | None = None) -> torch.Tensor:
        """Greedy nearest-codeword search on the running residual.

        Keeps one residual buffer (updated in place), never an N x K one-hot.

        Args:
            z: [N, D, H, W] (any float dtype; distances are fp32).
            num_stages: encode only the first ``num_stages`` stages (default all); the
                result equals the first stages of the full encoding.

        Returns:
            [N, num_stages, H, W] int64 indices.
        """
        n, _, h, w = self._check_shape(z)
        stages = self._stage_count(num_stages)
        with torch.autocast(device_type=z.device.type, enabled=False):
            residual = self._flatten(z)
            indices = torch.empty(n, stages, h * w, dtype=torch.long, device=z.device)
            for stage in range(stages):
                codebook = self.codebooks[stage]
                stage_indices = nearest_codeword(residual, codebook)
                indices[:, stage] = stage_indices.view(n, h * w)
                if stage + 1 < stages:
                    residual -= F.embedding(stage_indices, codebook)
        return indices.view(n, stages, h, w)

    def _stage_count(self, num_stages: int | None) -> int:
        if num_stages is None:
            return self.num_stages
        if not 1 <= int(num_stages) <= self.num_stages:
            raise ValueError(f"num_stages must be in 1..{self.num_stages}, got {num_stages}")
        return int(num_stages)

    @torch.no_grad()
    def decode(self, indices: torch.Tensor) -> torch.Tensor:
        """Sum of the looked-up codewords.

        Args:
            indices: [N, s, H, W] integer codes in ``[0, K)`` of the first ``s`` stages,
                ``1 <= s <= n_q`` (a prefix decodes to the coarser reconstruction).

        Returns:
            [N, D, H, W] float32.
        """
        if indices.dim() != 4 or not 1 <= indices.shape[1] <= self.num_stages:
            raise ValueError(
                f"expected indices of shape [N, s, H, W] with 1 <= s <= {self.num_stages}, got {tuple(indices.shape)}"
            )
        if indices.dtype.is_floating_point or indices.dtype == torch.bool:
            raise ValueError(f"indices must be an integer tensor, got {indices.dtype}")
        if indices.numel() and (int(indices.min()) < 0 or int(indices.max()) >= self.codebook_size):
            raise ValueError(f"indices out of range [0, {self.codebook_size})")
        n, stages, h, w = indices.shape
        flat = indices.long().permute(1, 0, 2, 3).reshape(stages, -1)
        return self._lookup_sum(flat).view(n, h, w, self.dim).permute(0, 3, 1, 2)

    @torch.no_grad()
    def decode_partial(self, indices: torch.Tensor, stage_counts: torch.Tensor) -> torch.Tensor:
        """Sum of the codewords of each pixel's received stages.

        Args:
            indices: [N, s, H, W] integer codes (``s <= n_q``); entries at or beyond a
                pixel's stage count are ignored (they may be -1).
            stage_counts: [N, H, W] stages to use per pixel (0 gives a zero vector).

        Returns:
            [N, D, H, W] float32; where ``stage_counts == s`` it equals :meth:`decode`
            bit for bit.
        """
        if indices.dim() != 4 or not 1 <= indices.shape[1] <= self.num_stages:
            raise ValueError(f"expected indices [N, s, H, W] with 1 <= s <= {self.num_stages}, got {tuple(indices.shape)}")
        n, stages, h, w = indices.shape
        if tuple(stage_counts.shape) != (n, h, w):
            raise ValueError(f"stage_counts must have shape {(n, h, w)}, got {tuple(stage_counts.shape)}")
        device = self.codebooks.device
        counts = stage_counts.to(device).reshape(-1)
        flat = indices.long().to(device).permute(1, 0, 2, 3).reshape(stages, -1)
        total = torch.zeros(flat.shape[1], self.dim, device=device)
        for stage in range(stages):
            use = counts > stage
            codes = torch.where(use, flat[stage], torch.zeros_like(flat[stage]))
            if bool(use.any()) and (int(codes.min()) < 0 or int(codes.max()) >= self.codebook_size):
                raise ValueError(f"indices out of range [0, {self.codebook_size})")
            total += torch.where(use[:, None], F.embedding(codes, self.codebooks[stage]), torch.zeros((), device=device))
        return total.view(n, h, w, self.dim).permute(0, 3, 1, 2)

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
        active = self._draw_active_stages() if self.training else self.num_stages
        self.last_active_stages = active
        with torch.autocast(device_type=z.device.type, enabled=False):
            flat = self._flatten(z)
            if self.training and not bool(self.initialized):
                self._kmeans_init(flat)
            flat_indices, quantized_flat, residuals = self._quantize_for_training(flat, active)
            if self.training:
                self._ema_update(flat_indices, residuals, active)
                self._revive_dead_codes(residuals, active)
        # Same memory layout as decode(), so downstream convs round identically on both paths.
        quantized = quantized_flat.view(n, h, w, self.dim).permute(0, 3, 1, 2).to(z.dtype)
        # The loss runs on a contiguous copy: a strided MSE (and its backward) is several times slower.
        commit_loss = F.mse_loss(z, quantized.detach().contiguous(memory_format=torch.contiguous_format))
        # z - z.detach() is exactly zero, so the value equals decode(indices[:, :active]) bit for bit.
        straight_through = quantized + (z - z.detach())
        return QuantizerOutput(straight_through, self._indices_layout(flat_indices, n, h, w), commit_loss, active)

    def _draw_active_stages(self) -> int:
        """Stages used by this training batch: n_q, or a random prefix under quantizer dropout."""
        if self.quantizer_dropout <= 0 or self.num_stages == 1:
            return self.num_stages
        draw = torch.zeros((), dtype=torch.long)
        if float(torch.rand(())) < self.quantizer_dropout:
            draw.fill_(int(torch.randint(self.dropout_min_stages, self.num_stages + 1, ())))
        else:
            draw.fill_(self.num_stages)
        if self.sync_distributed and _distributed_world_size() > 1:
            draw = draw.to(self.codebooks.device)
            dist.broadcast(draw, src=0)
        return int(draw)

    @torch.no_grad()
    def _quantize_for_training(
        self, flat: torch.Tensor, active: int | None = None
    ) -> tuple[torch.Tensor, torch.Tensor, list[torch.Tensor]]:
        """Greedy RVQ keeping every residual.

        Returns:
            indices [n_q, M]; the quantized sum [M, D] of the first ``active`` stages
            (default all), accumulated exactly as :meth:`_lookup_sum` does; residuals,
            n_q + 1 tensors [M, D]: the input of each stage, then what the last stage left.
        """
        active = self.num_stages if active is None else active
        indices = torch.empty(self.num_stages, flat.shape[0], dtype=torch.long, device=flat.device)
        total = torch.zeros_like(flat)
        residuals = [flat]
        for stage in range(self.num_stages):
            codebook = self.codebooks[stage]
            indices[stage] = nearest_codeword(residuals[-1], codebook)
            codewords = F.embedding(indices[stage], codebook)
            if stage < active:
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
        self.broadcast_from_rank0(self.codebooks, self.ema_counts, self.ema_sums)
        self.initialized.fill_(True)

    @torch.no_grad()
    def _ema_update(self, flat_indices: torch.Tensor, residuals: list[torch.Tensor], active: int | None = None) -> None:
        active = self.num_stages if active is None else active
        hits = torch.zeros_like(self.ema_counts)
        sums = torch.zeros_like(self.ema_sums)
        for stage in range(self.num_stages):
            hits[stage] = torch.bincount(flat_indices[stage], minlength=self.codebook_size).to(hits.dtype)
            sums[stage].index_add_(0, flat_indices[stage], residuals[stage])
        if self.sync_distributed and _distributed_world_size() > 1:
            dist.all_reduce(hits)
            dist.all_reduce(sums)
        if active == self.num_stages:
            self.ema_counts.lerp_(hits, self.ema_alpha)
            self.ema_sums.lerp_(sums, self.ema_alpha)
            self._refresh_codebooks()
        else:  # quantizer dropout: stages beyond the prefix keep their state
            self.ema_counts[:active].lerp_(hits[:active], self.ema_alpha)
            self.ema_sums[:active].lerp_(sums[:active], self.ema_alpha)
            self._refresh_codebooks(active)

    def _refresh_codebooks(self, active: int | None = None) -> None:
        """codebooks = ema_sums / Laplace-smoothed ema_counts (of the first ``active`` stages)."""
        active = self.num_stages if active is None else active
        counts = self.ema_counts[:active]
        total = counts.sum(dim=1, keepdim=True)
        smoothed = (counts + self.eps) / (total + self.codebook_size * self.eps) * total
        self.codebooks[:active].copy_(self.ema_sums[:active] / smoothed.unsqueeze(-1))

    @torch.no_grad()
    def _revive_dead_codes(self, residuals: list[torch.Tensor], active: int | None = None) -> None:
        if self.dead_code_threshold <= 0:
            return
        active = self.num_stages if active is None else active
        dead = self.ema_counts < self.dead_code_threshold
        dead[active:] = False
        if not bool(dead.any()):
            return
        revived = torch.zeros(dead.shape, dtype=torch.uint8, device=dead.device)  # uint8: gloo-safe
        for stage in range(active):
            dead_codes = dead[stage].nonzero().flatten()
            error = residuals[stage + 1].square().sum(dim=1)
            # Only poorly coded vectors are candidates: when the batch is coded exactly
            # (e.g. all background), reviving would only duplicate existing codes.
            count = min(dead_codes.numel(), int((error > 0).sum()))
            if count == 0:
                continue
            chosen = sample_by_weight(error, count)
            self.codebooks[stage, dead_codes[:count]] = residuals[stage][chosen]
            revived[stage, dead_codes[:count]] = 1
        self.broadcast_from_rank0(self.codebooks, revived)
        revived = revived.bool()
        self.ema_counts[revived] = self.dead_code_threshold
        self.ema_sums[revived] = self.codebooks[revived] * self.dead_code_threshold

    def broadcast_from_rank0(self, *tensors: torch.Tensor) -> None:
        """Overwrite ``tensors`` with rank 0's copies under ``torch.distributed`` (with
        ``sync_distributed``); a no-op in a single process."""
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
