"""CoBEVT's fused axial ("swap") attention over agents: ``SwapFusionEncoder``.

Same hypes block (``fax_fusion``), call signature and parameter names as OpenCOOD main's
``opencood/models/fuse_modules/swap_fusion_modules.py``, written for this package in
plain PyTorch.

Each block attends jointly over agents and space, twice:

* window attention: the map is cut into non-overlapping ``w x w`` windows; the tokens of
  one window of every agent (``L * w * w`` tokens) attend to each other (local context);
* grid attention: the same, over a dilated ``w x w`` grid whose points are ``H / w``
  (``W / w``) pixels apart, so every group spans the whole map (global context).

Each attention and each MLP is a pre-LayerNorm residual unit; the attention adds a
learned relative-position bias over (agent, row, column) offsets, as in main.

Masks: ``mask`` says which agents are real. Masked (padding) agents are removed from
the keys of every attention and from the final reduction over agents, so the output is
the same whatever the padding agents' features hold. (Main masks the keys too, but then
averages over all ``max_cav`` agent slots, padding included; ``agent_reduce: mean``
selects that behaviour.) With ``mask: false`` the attention masks nothing, as main's
``SwapFusionBlock`` (padding agents then take part as keys).

State dicts are main's for both values of ``mask`` (main builds ``SwapFusionBlockMask``
for ``mask: true`` and ``SwapFusionBlock``, whose units sit in an ``nn.Sequential``,
for ``mask: false``; :class:`SwapFusionBlockMask` and :class:`SwapFusionBlock` here have
those names and compute the same thing).
"""

from __future__ import annotations

from typing import Any

import torch
from torch import nn

#: ``fax_fusion`` keys and their defaults (``None``: required). ``agent_reduce`` is ours.
FAX_DEFAULTS: dict[str, Any] = {
    "input_dim": None,
    "mlp_dim": None,
    "agent_size": None,
    "window_size": None,
    "dim_head": 32,
    "drop_out": 0.0,
    "depth": 1,
    "mask": True,
    "agent_reduce": "masked_mean",
}
AGENT_REDUCTIONS = ("masked_mean", "mean")


def relative_position_index(agents: int, window: int) -> torch.Tensor:
    """[n, n] index into a (2A-1)(2w-1)^2 bias table, n = agents * window^2.

    Tokens are ordered agent-major, then row, then column, so the index of the first
    ``a`` agents is the top-left ``[a w^2, a w^2]`` block.
    """
    grid = torch.stack(
        torch.meshgrid(torch.arange(agents), torch.arange(window), torch.arange(window), indexing="ij")
    ).flatten(1)  # [3, n]
    offset = grid[:, :, None] - grid[:, None, :]  # [3, n, n], in (-size, size)
    span = 2 * window - 1
    return (offset[0] + agents - 1) * span * span + (offset[1] + window - 1) * span + (offset[2] + window - 1)


class AgentWindowAttention(nn.Module):
    """Multi-head self-attention inside token groups that span several agents.

    Input ``x`` [G, L, w, w, C] (G groups: batch x windows), key mask ``valid`` [G, L, w, w]
    (bool, True = real agent; None: all real); output has the shape of ``x``. Queries of
    a group whose keys are all masked get a zero output.
    """

    def __init__(self, dim: int, dim_head: int = 32, dropout: float = 0.0, agent_size: int = 5,
                 window_size: int = 4) -> None:
        super().__init__()
        if dim % dim_head != 0:
            raise ValueError(f"fax_fusion: input_dim {dim} is not divisible by dim_head {dim_head}")
        self.heads = dim // dim_head
        self.dim_head = dim_head
        self.scale = dim_head ** -0.5
        self.agent_size = agent_size
        self.window_size = window_size
        self.to_qkv = nn.Linear(dim, 3 * dim, bias=False)
        self.to_out = nn.Sequential(nn.Linear(dim, dim, bias=False), nn.Dropout(dropout))
        span = 2 * window_size - 1
        self.relative_position_bias_table = nn.Embedding((2 * agent_size - 1) * span * span, self.heads)
        self.register_buffer("relative_position_index", relative_position_index(agent_size, window_size))

    def forward(self, x: torch.Tensor, valid: torch.Tensor | None = None) -> torch.Tensor:
        groups, agents, wh, ww, dim = x.shape
        if agents > self.agent_size:
            raise ValueError(f"{agents} agents but fax_fusion.agent_size is {self.agent_size}")
        n = agents * wh * ww
        q, k, v = self.to_qkv(x.reshape(groups, n, dim)).chunk(3, dim=-1)
        q, k, v = (t.reshape(groups, n, self.heads, self.dim_head).transpose(1, 2) for t in (q, k, v))
        sim = (q * self.scale) @ k.transpose(-2, -1)  # [G, heads, n, n]
        index = self.relative_position_index[:n, :n]
        sim = sim + self.relative_position_bias_table(index).permute(2, 0, 1)
        if valid is not None:
            keys = valid.reshape(groups, 1, 1, n)
            sim = sim.masked_fill(~keys, torch.finfo(sim.dtype).min)
            attn = sim.softmax(dim=-1) * keys.any(dim=-1, keepdim=True)
        else:
            attn = sim.softmax(dim=-1)
        out = (attn @ v).transpose(1, 2).reshape(groups, agents, wh, ww, dim)
        return self.to_out(out)


class PreNormResidual(nn.Module):
    """``x + fn(LayerNorm(x), **kw)`` over the last (channel) axis."""

    def __init__(self, dim: int, fn: nn.Module) -> None:
        super().__init__()
        self.norm = nn.LayerNorm(dim)
        self.fn = fn

    def forward(self, x: torch.Tensor, **kwargs: Any) -> torch.Tensor:
        return x + self.fn(self.norm(x), **kwargs)


class FeedForward(nn.Module):
    """Linear -> GELU -> dropout -> linear -> dropout, on [..., C]."""

    def __init__(self, dim: int, hidden_dim: int, dropout: float = 0.0) -> None:
        super().__init__()
        self.net = nn.Sequential(nn.Linear(dim, hidden_dim), nn.GELU(), nn.Dropout(dropout),
                                 nn.Linear(hidden_dim, dim), nn.Dropout(dropout))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x)


def _to_groups(t: torch.Tensor, window: int, grid: bool) -> torch.Tensor:
    """[B, L, H, W, *rest] -> [B * H/w * W/w, L, w, w, *rest] (window or dilated grid groups)."""
    b, l, h, w, *rest = t.shape
    x_n, y_n = h // window, w // window
    if grid:  # row = i * (H / w) + x: the w members of a group are H / w apart
        t = t.reshape(b, l, window, x_n, window, y_n, *rest)
        order = (0, 3, 5, 1, 2, 4)
    else:  # row = x * w + i: a group is one w x w window
        t = t.reshape(b, l, x_n, window, y_n, window, *rest)
        order = (0, 2, 4, 1, 3, 5)
    t = t.permute(*order, *range(6, t.dim()))
    return t.reshape(b * x_n * y_n, l, window, window, *rest)


def _from_groups(t: torch.Tensor, batch: int, height: int, width: int, grid: bool) -> torch.Tensor:
    """Inverse of :func:`_to_groups` for [G, L, w, w, C] -> [B, L, H, W, C]."""
    _, l, window, _, c = t.shape
    x_n, y_n = height // window, width // window
    t = t.reshape(batch, x_n, y_n, l, window, window, c)
    if grid:
        t = t.permute(0, 3, 4, 1, 5, 2, 6)  # b l i x j y c
    else:
        t = t.permute(0, 3, 1, 4, 2, 5, 6)  # b l x i y j c
    return t.reshape(batch, l, height, width, c)


class SwapFusionBlockMask(nn.Module):
    """Window attention + MLP, then grid attention + MLP, on channels-last maps.

    ``x`` [B, L, H, W, C], ``valid`` [B, L, H, W] bool or None -> [B, L, H, W, C].
    Parameter names are those of main's block for ``mask: true`` (``SwapFusionBlockMask``):
    ``window_attention``, ``window_ffd``, ``grid_attention``, ``grid_ffd``.
    """

    def __init__(self, input_dim: int, mlp_dim: int, dim_head: int, window_size: int, agent_size: int,
                 drop_out: float) -> None:
        super().__init__()
        self.window_size = window_size
        units = _swap_units(input_dim, mlp_dim, dim_head, window_size, agent_size, drop_out)
        self.window_attention, self.window_ffd, self.grid_attention, self.grid_ffd = units

    def units(self) -> tuple[nn.Module, nn.Module, nn.Module, nn.Module]:
        """(window attention, window MLP, grid attention, grid MLP)."""
        return self.window_attention, self.window_ffd, self.grid_attention, self.grid_ffd

    def forward(self, x: torch.Tensor, valid: torch.Tensor | None = None) -> torch.Tensor:
        b, _, h, w, _ = x.shape
        window_attention, window_ffd, grid_attention, grid_ffd = self.units()
        for grid, attn, ffd in ((False, window_attention, window_ffd), (True, grid_attention, grid_ffd)):
            groups = _to_groups(x, self.window_size, grid)
            group_valid = None if valid is None else _to_groups(valid, self.window_size, grid)
            groups = ffd(attn(groups, valid=group_valid))
            x = _from_groups(groups, b, h, w, grid)
        return x


class SwapFusionBlock(SwapFusionBlockMask):
    """The same block with the parameter names of main's block for ``mask: false``.

    Main keeps that block in an ``nn.Sequential`` named ``block`` whose entries 1, 2, 5, 6
    are the four units (the others are layout changes without parameters; here
    ``nn.Identity``), so its keys are ``block.1.*``, ``block.2.*``, ``block.5.*``,
    ``block.6.*``. The computation is :class:`SwapFusionBlockMask`'s.
    """

    def __init__(self, input_dim: int, mlp_dim: int, dim_head: int, window_size: int, agent_size: int,
                 drop_out: float) -> None:
        nn.Module.__init__(self)
        self.window_size = window_size
        wa, wf, ga, gf = _swap_units(input_dim, mlp_dim, dim_head, window_size, agent_size, drop_out)
        self.block = nn.Sequential(nn.Identity(), wa, wf, nn.Identity(), nn.Identity(), ga, gf, nn.Identity())

    def units(self) -> tuple[nn.Module, nn.Module, nn.Module, nn.Module]:
        return self.block[1], self.block[2], self.block[5], self.block[6]

    @property
    def window_attention(self) -> nn.Module:
        return self.block[1]

    @property
    def window_ffd(self) -> nn.Module:
        return self.block[2]

    @property
    def grid_attention(self) -> nn.Module:
        return self.block[5]

    @property
    def grid_ffd(self) -> nn.Module:
        return self.block[6]


def _swap_units(input_dim: int, mlp_dim: int, dim_head: int, window_size: int, agent_size: int,
                drop_out: float) -> tuple[nn.Module, nn.Module, nn.Module, nn.Module]:
    """Window attention, window MLP, grid attention, grid MLP (pre-norm residual units)."""

    def attention() -> PreNormResidual:
        return PreNormResidual(input_dim, AgentWindowAttention(input_dim, dim_head, drop_out, agent_size,
                                                               window_size))

    def ffd() -> PreNormResidual:
        return PreNormResidual(input_dim, FeedForward(input_dim, mlp_dim, drop_out))

    return attention(), ffd(), attention(), ffd()


class SwapFusionEncoder(nn.Module):
    """CoBEVT fusion: ``depth`` swap blocks over all agents, reduction over agents, MLP head.

    Args:
        args: the ``fax_fusion`` block: ``input_dim`` (C), ``mlp_dim``, ``agent_size``
            (largest L), ``window_size`` (w), ``dim_head``, ``drop_out``, ``depth``,
            ``mask`` (true: padding agents are masked out of the attention), and ours,
            ``agent_reduce``: ``masked_mean`` (default: mean over the real agents) or
            ``mean`` (main's: mean over all L slots).

    Forward: ``x`` [B, L, C, H, W] and ``mask`` [B, L] (1/True = real agent; main's
    [B, H, W, 1, L] per-pixel form is accepted too; None = all real) -> [B, C, H, W].
    H and W must be divisible by ``window_size``.
    """

    def __init__(self, args: dict[str, Any]) -> None:
        super().__init__()
        missing = [k for k, v in FAX_DEFAULTS.items() if v is None and k not in args]
        if missing:
            raise ValueError(f"fax_fusion lacks {missing}")
        cfg = {**FAX_DEFAULTS, **args}
        if cfg["agent_reduce"] not in AGENT_REDUCTIONS:
            raise ValueError(f"fax_fusion.agent_reduce must be one of {AGENT_REDUCTIONS}, got {cfg['agent_reduce']!r}")
        self.input_dim = int(cfg["input_dim"])
        self.window_size = int(cfg["window_size"])
        self.agent_size = int(cfg["agent_size"])
        self.depth = int(cfg["depth"])
        self.mask = bool(cfg["mask"])
        self.agent_reduce = cfg["agent_reduce"]
        if self.window_size < 1 or self.agent_size < 1 or self.depth < 0:
            raise ValueError("fax_fusion: window_size and agent_size must be >= 1 and depth >= 0")
        # main's two block classes (mask true / false) differ only in their parameter names
        block = SwapFusionBlockMask if self.mask else SwapFusionBlock
        self.layers = nn.ModuleList(
            block(self.input_dim, int(cfg["mlp_dim"]), int(cfg["dim_head"]), self.window_size,
                  self.agent_size, float(cfg["drop_out"]))
            for _ in range(self.depth)
        )
        # Entries 0 and 1 hold no parameters (main's agent reduction and layout change;
        # here the reduction needs the mask and runs before), so parameter names are main's.
        self.mlp_head = nn.Sequential(nn.Identity(), nn.Identity(), nn.LayerNorm(self.input_dim),
                                      nn.Linear(self.input_dim, self.input_dim))

    def agent_mask(self, mask: torch.Tensor | None, x: torch.Tensor) -> torch.Tensor:
        """Any accepted mask form -> bool [B, L, H, W] (True = real agent)."""
        b, l, _, h, w = x.shape
        if mask is None:
            return torch.ones(b, l, h, w, dtype=torch.bool, device=x.device)
        mask = mask.to(device=x.device) != 0
        if mask.shape == (b, l):
            return mask[:, :, None, None].expand(b, l, h, w)
        if mask.shape == (b, h, w, 1, l):
            return mask[:, :, :, 0, :].permute(0, 3, 1, 2)
        raise ValueError(f"mask must be [B, L] = {[b, l]} or [B, H, W, 1, L]; got {list(mask.shape)}")

    def forward(self, x: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
        if x.dim() != 5 or x.shape[2] != self.input_dim:
            raise ValueError(f"x must be [B, L, {self.input_dim}, H, W]; got {list(x.shape)}")
        b, l, _, h, w = x.shape
        if h % self.window_size or w % self.window_size:
            raise ValueError(f"feature map {h} x {w} is not divisible by fax_fusion.window_size {self.window_size}")
        if l > self.agent_size:
            raise ValueError(f"{l} agents but fax_fusion.agent_size is {self.agent_size}")
        valid = self.agent_mask(mask, x)
        feats = x.permute(0, 1, 3, 4, 2)  # B, L, H, W, C
        for block in self.layers:
            feats = block(feats, valid if self.mask else None)
        if self.agent_reduce == "mean":
            fused = feats.mean(dim=1)
        else:
            keep = valid.unsqueeze(-1)
            count = keep.sum(dim=1).clamp(min=1).to(feats.dtype)
            fused = torch.where(keep, feats, feats.new_zeros(())).sum(dim=1) / count
        return self.mlp_head(fused).permute(0, 3, 1, 2).contiguous()
