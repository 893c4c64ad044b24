"""Split attention: a learned, per-agent soft choice between the outputs of several branches.

Used by :class:`~revqom_plugin.fusion.mswin.PyramidWindowAttention` to fuse its window
sizes. Parameter names and shapes are OpenCOOD main's
(``opencood/models/sub_modules/split_attn.py``: ``fc1``, ``bn1``, ``fc2``). Main builds
it with 256 channels and exactly three branches whatever the model; here it is sized to
the model's ``dim`` and takes any number of branches, which is the same module whenever
main's can run (``dim`` 256, three window sizes).
"""

from __future__ import annotations

import torch
from torch import nn


class SplitAttn(nn.Module):
    """Fuse ``n`` branch outputs [B, L, H, W, C] into one with channel-wise branch weights.

    The branches are summed and averaged over H, W (one descriptor per agent), passed
    through ``fc1`` (Linear, no bias) -> ``bn1`` (LayerNorm) -> ReLU -> ``fc2`` (Linear
    C -> n*C, no bias, laid out branch-major); a softmax over the ``n`` branches (a
    sigmoid when ``n == 1``) gives per-agent, per-channel weights.

    Args:
        input_dim: channels C of every branch.
        num_branches: number of branches ``n`` (main: always 3).
    """

    def __init__(self, input_dim: int, num_branches: int = 3) -> None:
        super().__init__()
        if num_branches < 1:
            raise ValueError(f"num_branches must be >= 1, got {num_branches}")
        self.input_dim = input_dim
        self.num_branches = num_branches
        self.fc1 = nn.Linear(input_dim, input_dim, bias=False)
        self.bn1 = nn.LayerNorm(input_dim)
        self.act1 = nn.ReLU()
        self.fc2 = nn.Linear(input_dim, input_dim * num_branches, bias=False)

    @property
    def dim(self) -> int:
        return self.input_dim

    def forward(self, branches: list[torch.Tensor]) -> torch.Tensor:
        """branches: ``n`` tensors [B, L, H, W, C] -> [B, L, H, W, C]."""
        if len(branches) != self.num_branches:
            raise ValueError(f"expected {self.num_branches} branches, got {len(branches)}")
        stacked = torch.stack(branches, dim=0)  # [n, B, L, H, W, C]
        descriptor = stacked.sum(dim=0).mean(dim=(2, 3))  # [B, L, C]
        logits = self.fc2(self.act1(self.bn1(self.fc1(descriptor))))  # [B, L, n*C]
        logits = logits.view(*logits.shape[:2], self.num_branches, self.input_dim)
        if self.num_branches == 1:
            weights = torch.sigmoid(logits)
        else:
            weights = torch.softmax(logits, dim=2)
        # [n, B, L, 1, 1, C]
        weights = weights.permute(2, 0, 1, 3).unsqueeze(3).unsqueeze(3)
        return (stacked * weights).sum(dim=0)
