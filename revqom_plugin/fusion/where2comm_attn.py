"""Where2comm fusion (Hu et al., NeurIPS 2022), with OpenCOOD main's interface.

OpenCOOD main keeps this in ``opencood/models/fuse_modules/where2comm_fuse.py``; this is
our own implementation of the same behaviour (same hypes keys, same state-dict keys):

1. **Confidence** of every agent: ``max over anchors of sigmoid(psm_single)``
   [N, 1, H, W], optionally smoothed by a fixed Gaussian kernel
   (``communication.gaussian_smooth``).
2. **Selection** (:class:`Communication`): in training a random top-K per agent, with
   ``K = floor(u * H * W)``, ``u ~ U(0, 1)`` drawn once per sample (the same K for every
   agent of the sample); in evaluation the pixels whose confidence is strictly above
   ``communication.threshold`` (a threshold of 0 or none keeps every pixel).
   The rate of a sample is ``selected pixels / (L * H * W)`` counted *before* the ego is
   forced to keep its whole map (so the ego's own selection is counted, as in main); the
   reported ``com`` is the mean of the per-sample rates. ``fully: true`` sends everything
   (rate 1).
3. **Sparse message**: features are multiplied by the masks, so non-selected pixels of
   collaborators are zero; the ego's mask is all ones.
4. **Fusion** (:class:`AttentionFusion`): per-pixel scaled dot-product attention over the
   agents of one sample, parameter-free, keeping the ego's row. Masked collaborator
   pixels are zero vectors that still take part in the softmax (as in main).

Single scale fuses the map it is given (after ``shrink_conv`` and the compressor). Multi
scale runs the model's ``BaseBEVBackbone`` blocks itself: the masks (resized bilinearly to
the first block's output when sizes differ, as main) are applied to the first block's
output, every level is fused, then the backbone's deblocks upsample and concatenate.

The masks of the last forward are kept in ``Where2comm.last`` (:class:`CommunicationRecord`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn


@dataclass
class CommunicationRecord:
    """What :class:`Communication` decided on the last forward pass.

    Attributes:
        selected: [sum(record_len), 1, H, W] 0/1 selection by confidence, before the ego
            override (what ``rate`` counts). All ones with ``fully``.
        masks: [sum(record_len), 1, H, W] masks multiplied into the features: ``selected``
            with every ego row set to ones.
        record_len: [B] agents per sample (ego first in each sample).
        rate: 0-dim tensor, mean over samples of ``selected.sum() / (L * H * W)``.
    """

    selected: torch.Tensor
    masks: torch.Tensor
    record_len: torch.Tensor
    rate: torch.Tensor

    @property
    def ego_index(self) -> torch.Tensor:
        """[B] row of each sample's ego in the stacked agent dimension."""
        return ego_rows(self.record_len)

    def transmitted_pixels(self) -> torch.Tensor:
        """[sum(record_len)] pixels each agent sends to its ego (0 for the ego itself)."""
        counts = self.masks.flatten(1).sum(dim=1)
        counts[self.ego_index] = 0
        return counts


def ego_rows(record_len: torch.Tensor) -> torch.Tensor:
    """[B] index of each sample's first agent (the ego) among the stacked agents."""
    record_len = torch.as_tensor(record_len).long().cpu()
    return torch.cumsum(record_len, 0) - record_len


def gaussian_kernel(k_size: int, sigma: float) -> torch.Tensor:
    """[k, k] kernel ``exp(-(x^2 + y^2) / (2 sigma^2)) / (2 pi sigma)``, centred.

    This is the (unnormalised) kernel OpenCOOD main uses, so thresholds mean the same.
    """
    offsets = torch.arange(k_size, dtype=torch.float64) - k_size // 2
    squared = offsets[:, None] ** 2 + offsets[None, :] ** 2
    return (torch.exp(-squared / (2.0 * sigma**2)) / (2.0 * math.pi * sigma)).float()


class Communication(nn.Module):
    """Which pixels each agent sends: confidence maps -> 0/1 masks and the rate.

    Hypes (``where2comm_fusion.communication``): ``threshold`` (eval), ``round``
    (only 1 is supported, as in main), ``gaussian_smooth: {k_size, c_sigma}`` (optional).
    The smoothing kernel is a fixed ``Conv2d`` named ``gaussian_filter`` (so main's
    checkpoints load); it is not trained.
    """

    def __init__(self, args: dict) -> None:
        super().__init__()
        self.threshold = float(args.get("threshold", 0) or 0)
        rounds = int(args.get("round", 1))
        if rounds != 1:
            raise ValueError(f"where2comm_fusion.communication.round = {rounds}: only 1 round is supported")
        smooth = args.get("gaussian_smooth")
        self.smooth = smooth is not None
        if self.smooth:
            k_size = int(smooth["k_size"])
            self.gaussian_filter = nn.Conv2d(1, 1, kernel_size=k_size, stride=1, padding=(k_size - 1) // 2)
            with torch.no_grad():
                self.gaussian_filter.weight.copy_(gaussian_kernel(k_size, float(smooth["c_sigma"]))[None, None])
                self.gaussian_filter.bias.zero_()
            for parameter in self.gaussian_filter.parameters():
                parameter.requires_grad = False

    def confidence(self, psm_single: torch.Tensor) -> torch.Tensor:
        """[N, anchors, H, W] logits -> [N, 1, H, W] (smoothed) objectness confidence."""
        conf = psm_single.detach().sigmoid().amax(dim=1, keepdim=True)
        if self.smooth:
            conf = self.gaussian_filter(conf)
        return conf

    @torch.no_grad()
    def forward(self, psm_single: torch.Tensor, record_len: torch.Tensor) -> CommunicationRecord:
        """Select pixels from ``psm_single`` [sum(record_len), anchors, H, W]."""
        conf = self.confidence(psm_single)
        n, _, h, w = conf.shape
        lengths = torch.as_tensor(record_len).long().cpu()
        if int(lengths.sum()) != n:
            raise ValueError(f"record_len sums to {int(lengths.sum())} but psm_single has {n} agents")
        flat = conf.reshape(n, h * w)
        if self.training:
            # Random top-K: the same K for every agent of a sample, fresh per sample.
            k_per_sample = (torch.rand(len(lengths)) * (h * w)).long()
            k = torch.repeat_interleave(k_per_sample, lengths).to(flat.device)
            order = torch.argsort(flat, dim=1, descending=True)
            keep = (torch.arange(h * w, device=flat.device)[None, :] < k[:, None]).to(flat.dtype)
            selected = torch.zeros_like(flat).scatter_(1, order, keep)
        elif self.threshold:
            selected = (flat > self.threshold).to(flat.dtype)
        else:
            selected = torch.ones_like(flat)
        selected = selected.reshape(n, 1, h, w)
        return _finish(selected, lengths)


def _finish(selected: torch.Tensor, lengths: torch.Tensor) -> CommunicationRecord:
    """Per-sample rates from ``selected``, then the ego override."""
    per_sample = torch.stack([part.sum() / part.numel() for part in torch.split(selected, lengths.tolist())])
    masks = selected.clone()
    masks[ego_rows(lengths)] = 1.0
    return CommunicationRecord(selected=selected, masks=masks, record_len=lengths, rate=per_sample.mean())


class AttentionFusion(nn.Module):
    """Per-pixel scaled dot-product self-attention over agents; returns the ego's row.

    Only the ego's output is kept, so only the ego's query is computed:
    ``softmax_l(<x_0, x_l> / sqrt(feature_dim)) @ x_l`` at every pixel.
    """

    def __init__(self, feature_dim: int) -> None:
        super().__init__()
        self.feature_dim = int(feature_dim)

    def weights(self, x: torch.Tensor) -> torch.Tensor:
        """x: [L, C, H, W] (ego first) -> [L, 1, H, W], the ego query's softmax weight on
        each agent's map at every pixel (they sum to 1 over the agents)."""
        if x.shape[1] != self.feature_dim:
            raise ValueError(f"AttentionFusion({self.feature_dim}) got {x.shape[1]} channels")
        scores = (x * x[:1]).sum(dim=1, keepdim=True) / math.sqrt(self.feature_dim)  # [L, 1, H, W]
        return torch.softmax(scores, dim=0)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """x: [L, C, H, W] (ego first) -> [C, H, W]."""
        return (self.weights(x) * x).sum(dim=0)


class Where2comm(nn.Module):
    """Confidence-driven sparse communication + attention fusion.

    Hypes (``model.args.where2comm_fusion``): ``fully``, ``multi_scale``, ``in_channels``
    (single scale; default 256), ``layer_nums`` and ``num_filters`` (multi scale: one
    fusion per backbone level), ``communication`` (see :class:`Communication`);
    ``voxel_size`` and ``downsample_rate`` are accepted and unused (as in main).
    """

    def __init__(self, args: dict) -> None:
        super().__init__()
        self.fully = bool(args.get("fully", False))
        self.multi_scale = bool(args.get("multi_scale", False))
        self.discrete_ratio = args.get("voxel_size", [None])[0]
        self.downsample_rate = args.get("downsample_rate")
        if self.multi_scale:
            self.num_levels = len(args["layer_nums"])
            self.fuse_modules = nn.ModuleList(AttentionFusion(c) for c in args["num_filters"][: self.num_levels])
        else:
            self.num_levels = 1
            self.fuse_modules = AttentionFusion(args.get("in_channels", 256))
        self.naive_communication = Communication(args.get("communication", {}))
        self.last: CommunicationRecord | None = None

    def communicate(self, psm_single: torch.Tensor, record_len: torch.Tensor) -> CommunicationRecord:
        """Masks and rate for this forward (all ones and rate 1 with ``fully``)."""
        if self.fully:
            lengths = torch.as_tensor(record_len).long().cpu()
            ones = torch.ones_like(psm_single[:, :1]).detach()
            record = _finish(ones, lengths)
        else:
            record = self.naive_communication(psm_single, record_len)
        self.last = record
        return record

    @staticmethod
    def _fuse_samples(fuse: AttentionFusion, x: torch.Tensor, record_len: torch.Tensor) -> torch.Tensor:
        """[sum(record_len), C, H, W] -> [B, C, H, W], one fusion per sample."""
        lengths = torch.as_tensor(record_len).long().cpu().tolist()
        return torch.stack([fuse(part) for part in torch.split(x, lengths)])

    @staticmethod
    def _masks_at(record: CommunicationRecord, size: tuple[int, int]) -> torch.Tensor:
        masks = record.masks
        if tuple(masks.shape[-2:]) != tuple(size):
            masks = F.interpolate(masks, size=size, mode="bilinear", align_corners=False)
            masks[record.ego_index] = 1.0
        return masks

    def forward(
        self,
        x: torch.Tensor,
        psm_single: torch.Tensor,
        record_len: torch.Tensor,
        pairwise_t_matrix: torch.Tensor | None = None,
        backbone: nn.Module | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Fuse every sample's agents into its ego's map.

        Args:
            x: single scale: [sum(record_len), C, H, W] features to fuse; multi scale:
                [sum(record_len), 64, H0, W0] scattered pillars (``spatial_features``).
            psm_single: [sum(record_len), anchors, H, W] per-agent class logits.
            record_len: [B] agents per sample, ego first.
            pairwise_t_matrix: [B, max_cav, max_cav, 4, 4]; unused (features are
                already in the ego frame with ``proj_first``), kept for main's signature.
            backbone: the model's ``BaseBEVBackbone`` (multi scale only).

        Returns:
            fused [B, C_out, H', W'] and the communication rate (0-dim tensor).
        """
        record = self.communicate(psm_single, record_len)
        if not self.multi_scale:
            masked = x * self._masks_at(record, tuple(x.shape[-2:])).to(x.dtype)
            return self._fuse_samples(self.fuse_modules, masked, record_len), record.rate
        if backbone is None:
            raise ValueError("multi-scale Where2comm needs the model's backbone")
        ups = []
        for level in range(self.num_levels):
            x = backbone.blocks[level](x)
            if level == 0:
                x = x * self._masks_at(record, tuple(x.shape[-2:])).to(x.dtype)
            fused = self._fuse_samples(self.fuse_modules[level], x, record_len)
            ups.append(backbone.deblocks[level](fused) if len(backbone.deblocks) > 0 else fused)
        fused = torch.cat(ups, dim=1) if len(ups) > 1 else ups[0]
        if len(backbone.deblocks) > self.num_levels:
            fused = backbone.deblocks[-1](fused)
        return fused, record.rate
