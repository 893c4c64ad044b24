"""Multi-scale window attention (V2X-ViT's MSwin): local self-attention in several window sizes.

Every agent's BEV map is attended to on its own (no mixing between agents here): each
branch splits the map into non-overlapping ``w x w`` windows and runs multi-head
self-attention inside each window with a learned position bias; the branches (e.g.
windows 4, 8 and 16, with fewer heads of larger size for larger windows) are fused by
:class:`~revqom_plugin.fusion.split_attn.SplitAttn` or averaged.
Same hypes keys, parameter names and shapes as OpenCOOD main's
``opencood/models/fuse_modules/mswin.py`` (branches ``pwmsa.<i>``, each with ``to_qkv``,
``to_out.0`` and one ``pos_embedding`` table shared by its heads; ``split_attn``), so
main's checkpoints load; the attention itself is computed without Python loops.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import nn

from .split_attn import SplitAttn

FUSION_METHODS = ("split_attn", "naive")


def check_window_divisible(height: int, width: int, window_sizes: Sequence[int]) -> None:
    """Raise ValueError unless ``height`` and ``width`` are multiples of every window size."""
    bad = [w for w in window_sizes if height % w or width % w]
    if bad:
        need = math.lcm(*[int(w) for w in window_sizes])
        raise ValueError(
            f"multi-scale window attention needs the feature map's H and W to be divisible by "
            f"every window size {list(window_sizes)} (i.e. by {need}, the largest window being "
            f"{max(window_sizes)}); got H={height}, W={width}. Change the lidar range / voxel size "
            f"or pwindow_att_config.window_size."
        )


class BaseWindowAttention(nn.Module):
    """Multi-head self-attention inside non-overlapping ``window_size`` squares.

    Parameter names and shapes are OpenCOOD main's: ``to_qkv`` (no bias), ``to_out.0``,
    and one position-bias table ``pos_embedding`` shared by all heads.

    Args:
        dim: channels C in and out.
        heads: attention heads M.
        dim_head: channels per head.
        dropout: dropout on the output projection.
        window_size: window side ``w`` in pixels.
        relative_pos_embedding: a learned bias indexed by the relative offset (rows,
            columns) of the two pixels, a [2w-1, 2w-1] table; else a free bias per pixel
            pair, [w^2, w^2]. Either way one table for all heads, as in main.
    """

    def __init__(self, dim: int, heads: int, dim_head: int, dropout: float, window_size: int,
                 relative_pos_embedding: bool = True) -> None:
        super().__init__()
        if window_size < 1 or heads < 1 or dim_head < 1:
            raise ValueError("window_size, heads and dim_head must be >= 1")
        inner = heads * dim_head
        self.heads = heads
        self.dim_head = dim_head
        self.window_size = window_size
        self.scale = dim_head ** -0.5
        self.relative_pos_embedding = relative_pos_embedding
        self.to_qkv = nn.Linear(dim, 3 * inner, bias=False)
        w = window_size
        if relative_pos_embedding:
            ys, xs = torch.meshgrid(torch.arange(w), torch.arange(w), indexing="ij")
            coords = torch.stack([ys.flatten(), xs.flatten()], dim=-1)  # [w^2, 2] (row, column)
            # offset of key j from query i, shifted to [0, 2w-2] (main's convention: j - i)
            offsets = coords[None, :, :] - coords[:, None, :] + (w - 1)  # [w^2, w^2, 2]
            self.register_buffer("relative_index", offsets, persistent=False)
            self.pos_embedding = nn.Parameter(torch.zeros(2 * w - 1, 2 * w - 1))
        else:
            self.pos_embedding = nn.Parameter(torch.zeros(w * w, w * w))
        nn.init.trunc_normal_(self.pos_embedding, std=0.02)
        self.to_out = nn.Sequential(nn.Linear(inner, dim), nn.Dropout(dropout))

    def position_bias(self) -> torch.Tensor:
        """[w^2, w^2] bias added to the attention logits of every window and head."""
        if self.relative_pos_embedding:
            return self.pos_embedding[self.relative_index[..., 0], self.relative_index[..., 1]]
        return self.pos_embedding

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """x: [B, L, H, W, C] -> [B, L, H, W, C]; H and W must be multiples of ``window_size``."""
        b, l, h, w_, _ = x.shape
        ws, m, d = self.window_size, self.heads, self.dim_head
        check_window_divisible(h, w_, [ws])
        nh, nw = h // ws, w_ // ws
        qkv = self.to_qkv(x).view(b, l, nh, ws, nw, ws, 3, m, d)
        # -> [3, B, L, M, nh*nw, ws*ws, d]
        qkv = qkv.permute(6, 0, 1, 7, 2, 4, 3, 5, 8).reshape(3, b, l, m, nh * nw, ws * ws, d)
        q, k, v = qkv.unbind(0)
        logits = torch.matmul(q, k.transpose(-1, -2)) * self.scale
        logits = logits + self.position_bias()
        out = torch.matmul(logits.softmax(dim=-1), v)  # [B, L, M, nh*nw, ws*ws, d]
        out = out.view(b, l, m, nh, nw, ws, ws, d).permute(0, 1, 3, 5, 4, 6, 2, 7)
        return self.to_out(out.reshape(b, l, h, w_, m * d))


class PyramidWindowAttention(nn.Module):
    """Window attention at several window sizes, fused per agent.

    Args:
        dim: channels C.
        heads, dim_heads, window_size: one entry per branch (e.g. [16, 8, 4], [16, 32, 64],
            [4, 8, 16]).
        dropout: output dropout of every branch.
        relative_pos_embedding: see :class:`BaseWindowAttention`.
        fusion_method: ``"split_attn"`` (learned branch weights) or ``"naive"`` (mean).
    """

    def __init__(self, dim: int, heads: Sequence[int], dim_heads: Sequence[int], dropout: float,
                 window_size: Sequence[int], relative_pos_embedding: bool = True,
                 fusion_method: str = "split_attn") -> None:
        super().__init__()
        if not (isinstance(heads, Sequence) and isinstance(dim_heads, Sequence)
                and isinstance(window_size, Sequence)):
            raise ValueError("pwindow_att_config: heads, dim_head and window_size must be lists")
        if not (len(heads) == len(dim_heads) == len(window_size) >= 1):
            raise ValueError(
                f"pwindow_att_config: heads {list(heads)}, dim_head {list(dim_heads)} and "
                f"window_size {list(window_size)} must be non-empty lists of the same length")
        if fusion_method not in FUSION_METHODS:
            raise ValueError(f"pwindow_att_config.fusion_method must be one of {FUSION_METHODS}, "
                             f"got {fusion_method!r}")
        self.window_sizes = [int(w) for w in window_size]
        self.fusion_method = fusion_method
        self.pwmsa = nn.ModuleList(
            BaseWindowAttention(dim, int(m), int(d), dropout, int(w), relative_pos_embedding)
            for m, d, w in zip(heads, dim_heads, window_size)
        )
        if fusion_method == "split_attn":  # (main: always SplitAttn(256), three branches)
            self.split_attn = SplitAttn(dim, len(self.pwmsa))
        else:
            self.split_attn = None

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """x: [B, L, H, W, C] -> [B, L, H, W, C].

        Raises:
            ValueError: H or W is not divisible by every window size.
        """
        check_window_divisible(x.shape[2], x.shape[3], self.window_sizes)
        outputs = [branch(x) for branch in self.pwmsa]
        if self.split_attn is not None:
            return self.split_attn(outputs)
        return torch.stack(outputs, dim=0).mean(dim=0)
