"""Split attention: a learned, per-agent soft choice between the outputs of several branches.

Used by :class:`~revqom_plugin.fusion.mswin.PyramidWindowAttention`
to fuse its window sizes (OpenCOOD main: ``opencood/models/sub_modules/split_attn.py``,
which supports exactly three branches; this one takes any number).
"""

from __future__ import annotations

import torch
from torch import nn


class SplitAttn(nn.Module):
    """Fuse ``n`` branch outputs [B, L, H, W, C] into one with channel-wise branch weights.

    The branches are summed and averaged over H, W (one descriptor per agent), passed
    through ``Linear -> LayerNorm -> ReLU -> Linear(C -> n*C)``; a softmax over the ``n``
    branches (a sigmoid when ``n == 1``) gives per-agent, per-channel weights.

    Args:
        dim: channels C of every branch.
        num_branches: number of branches ``n``.
    """

    def __init__(self, dim: int, num_branches: int = 3) -> None:
        super().__init__()
        if num_branches < 1:
            raise ValueError(f"num_branches must be >= 1, got {num_branches}")
        self.dim = dim
        self.num_branches = num_branches
        self.squeeze = nn.Sequential(nn.Linear(dim, dim, bias=False), nn.LayerNorm(dim), nn.ReLU())
        self.excite = nn.Linear(dim, dim * num_branches, bias=False)

    def forward(self, branches: list[torch.Tensor]) -> torch.Tensor:
        """branches: ``n`` tensors [B, L, H, W, C] -> [B, L, H, W, C]."""
        if len(branches) != self.num_branches:
            raise ValueError(f"expected {self.num_branches} branches, got {len(branches)}")
        stacked = torch.stack(branches, dim=0)  # [n, B, L, H, W, C]
        descriptor = stacked.sum(dim=0).mean(dim=(2, 3))  # [B, L, C]
        logits = self.excite(self.squeeze(descriptor))  # [B, L, n*C]
        logits = logits.view(*logits.shape[:2], self.num_branches, self.dim)
        if self.num_branches == 1:
            weights = torch.sigmoid(logits)
        else:
            weights = torch.softmax(logits, dim=2)
        # [n, B, L, 1, 1, C]
        weights = weights.permute(2, 0, 1, 3).unsqueeze(3).unsqueeze(3)
        return (stacked * weights).sum(dim=0)
