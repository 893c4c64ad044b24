"""Heterogeneous multi-agent self-attention (V2X-ViT's HMSA), in the style of HGT.

Agents are nodes of two types, vehicle (0) and infrastructure (1), read from the infra
flag of ``prior_encoding``. At every BEV pixel, each agent attends to the other agents at
the same pixel:

* node-type-specific projections: query, key, value and output linear maps are chosen by
  the type of the agent they are applied to (``q_linears[t]``, ``k_linears[t]``,
  ``v_linears[t]``, ``a_linears[t]``, one ``nn.Linear`` per type);
* edge-type-specific interactions: for the edge ``i <- j`` of type
  ``e = type_i * T + type_j`` (4 edge types), the score is
  ``q_i^T W_att[e] k_j / sqrt(d)`` and the message is ``W_msg[e]^T v_j``, with one
  ``d x d`` matrix per head and edge type (``relation_att``, ``relation_msg``
  [4, M, d, d]);
* a key mask (padding agents, pixels outside a collaborator's warped field of view)
  removes the masked agents from the softmax, so they contribute nothing.

:class:`CavAttention` is the homogeneous variant (``use_hetero: false``): one ``to_qkv``
map (no bias) and ``to_out.0`` for every agent.

Parameter names, shapes and registration order are OpenCOOD main's
(``opencood/models/fuse_modules/hmsa.py`` and ``sub_modules/base_transformer.py``), so
state dicts load either way, and the maths is main's. Main loops over batch and agents
in Python; here the type-specific weights are gathered per agent and the edge types
handled by a one-hot over the (few) edge types, so it is vectorised. Masking uses the
dtype's minimum instead of ``-inf``, with masked weights set to exact zeros (a fully
masked row gives zeros, not NaN).
"""

from __future__ import annotations

import torch
from torch import nn


def _masked_softmax(scores: torch.Tensor, key_mask: torch.Tensor) -> torch.Tensor:
    """Softmax over the last axis with ``key_mask`` (broadcastable bool, True = keep)."""
    # a finite minimum instead of -inf: exp() still gives exact zeros for masked keys, and a
    # fully masked row (never the case with the ego present) gives zeros, not NaN gradients
    attn = scores.masked_fill(~key_mask, torch.finfo(scores.dtype).min).softmax(dim=-1)
    return attn.masked_fill(~key_mask, 0.0)


def _typed_linear(layers: nn.ModuleList, x: torch.Tensor, types: torch.Tensor) -> torch.Tensor:
    """``layers[types[b, l]](x[b, l])`` for every agent: x [B, L, H, W, in] -> [B, L, H, W, out]."""
    weight = torch.stack([layer.weight for layer in layers])[types]  # [B, L, out, in]
    bias = torch.stack([layer.bias for layer in layers])[types][:, :, None, None, :]  # [B, L, 1, 1, out]
    return torch.einsum("blhwc,bloc->blhwo", x, weight) + bias


class HGTCavAttention(nn.Module):
    """Heterogeneous attention across agents at each pixel.

    Args:
        dim: channels C in and out.
        heads: attention heads M.
        num_types: node types T (2: vehicle, infrastructure; 1: every agent a vehicle).
        num_relations: edge-type matrices (default ``T * T``; main: always 4).
        dim_head: channels d per head.
        dropout: dropout on the output.
    """

    def __init__(self, dim: int, heads: int, num_types: int = 2, num_relations: int | None = None,
                 dim_head: int = 64, dropout: float = 0.1) -> None:
        super().__init__()
        if heads < 1 or dim_head < 1 or num_types < 1:
            raise ValueError("heads, dim_head and num_types must be >= 1")
        num_relations = num_types * num_types if num_relations is None else int(num_relations)
        if num_relations < num_types * num_types:
            raise ValueError(f"num_relations ({num_relations}) must be at least num_types^2 ({num_types ** 2})")
        inner = heads * dim_head
        self.heads = heads
        self.dim_head = dim_head
        self.num_types = num_types
        self.num_relations = num_relations
        self.scale = dim_head ** -0.5
        self.drop_out = nn.Dropout(dropout)
        self.k_linears = nn.ModuleList(nn.Linear(dim, inner) for _ in range(num_types))
        self.q_linears = nn.ModuleList(nn.Linear(dim, inner) for _ in range(num_types))
        self.v_linears = nn.ModuleList(nn.Linear(dim, inner) for _ in range(num_types))
        self.a_linears = nn.ModuleList(nn.Linear(inner, dim) for _ in range(num_types))
        self.relation_att = nn.Parameter(torch.empty(num_relations, heads, dim_head, dim_head))
        self.relation_msg = nn.Parameter(torch.empty(num_relations, heads, dim_head, dim_head))
        for matrix in (*self.relation_att.data.view(-1, dim_head, dim_head),
                       *self.relation_msg.data.view(-1, dim_head, dim_head)):
            nn.init.xavier_uniform_(matrix)

    def node_types(self, prior_encoding: torch.Tensor) -> torch.Tensor:
        """[B, L, 3] (velocity, time delay, infra flag) -> [B, L] long node types."""
        if self.num_types == 1:
            return torch.zeros(prior_encoding.shape[:2], dtype=torch.long, device=prior_encoding.device)
        return prior_encoding[..., 2].round().long().clamp(0, self.num_types - 1)

    def forward(self, x: torch.Tensor, mask: torch.Tensor, prior_encoding: torch.Tensor) -> torch.Tensor:
        """Attend across agents.

        Args:
            x: [B, L, H, W, C] features.
            mask: [B, H, W, L] bool, True where agent ``j`` may be attended to at that pixel
                (every pixel needs at least one True: the ego's).
            prior_encoding: [B, L, 3] (velocity, time delay, infra flag).

        Returns:
            [B, L, H, W, C].
        """
        b, l, h, w, _ = x.shape
        m, d, r = self.heads, self.dim_head, self.num_relations
        types = self.node_types(prior_encoding)

        def split_heads(t: torch.Tensor) -> torch.Tensor:  # [B, L, H, W, M*d] -> [B, H, W, M, L, d]
            return t.view(b, l, h, w, m, d).permute(0, 2, 3, 4, 1, 5)

        q = split_heads(_typed_linear(self.q_linears, x, types))
        k = split_heads(_typed_linear(self.k_linears, x, types))
        v = split_heads(_typed_linear(self.v_linears, x, types))
        # edge type of i <- j, one-hot: [B, R, L, L]
        edge = types[:, :, None] * self.num_types + types[:, None, :]
        edge_onehot = nn.functional.one_hot(edge, r).permute(0, 3, 1, 2).to(x.dtype)
        # keys seen through every relation, W_att k: [B, H, W, R, M, L, d]
        k_rel = torch.einsum("rmpq,bhwmjq->bhwrmjp", self.relation_att, k)
        # messages through every relation, W_msg^T v: [B, H, W, R, M, L, d]
        v_rel = torch.einsum("rmqp,bhwmjq->bhwrmjp", self.relation_msg, v)
        # scores under every relation, then keep the edge's own: [B, H, W, M, L, L]
        scores = torch.einsum("bhwmip,bhwrmjp->bhwrmij", q, k_rel)
        scores = torch.einsum("bhwrmij,brij->bhwmij", scores, edge_onehot) * self.scale
        attn = _masked_softmax(scores, mask[:, :, :, None, None, :])  # keys masked: [B, H, W, 1, 1, L]
        # messages through each edge's own relation
        out = torch.einsum("bhwmij,brij,bhwrmjc->bhwmic", attn, edge_onehot, v_rel)
        out = out.permute(0, 4, 1, 2, 3, 5).reshape(b, l, h, w, m * d)
        return self.drop_out(_typed_linear(self.a_linears, out, types))


class CavAttention(nn.Module):
    """Homogeneous attention across agents at each pixel (``cav_att_config.use_hetero: false``).

    Args:
        dim: channels C in and out.
        heads: attention heads M.
        dim_head: channels d per head.
        dropout: dropout on the output projection.
    """

    def __init__(self, dim: int, heads: int, dim_head: int = 64, dropout: float = 0.1) -> None:
        super().__init__()
        if heads < 1 or dim_head < 1:
            raise ValueError("heads and dim_head must be >= 1")
        inner = heads * dim_head
        self.heads = heads
        self.dim_head = dim_head
        self.scale = dim_head ** -0.5
        self.to_qkv = nn.Linear(dim, 3 * inner, bias=False)
        self.to_out = nn.Sequential(nn.Linear(inner, dim), nn.Dropout(dropout))

    def forward(self, x: torch.Tensor, mask: torch.Tensor, prior_encoding: torch.Tensor | None = None) -> torch.Tensor:
        """x [B, L, H, W, C], mask [B, H, W, L] bool (keys), prior_encoding unused -> [B, L, H, W, C]."""
        b, l, h, w, _ = x.shape
        m, d = self.heads, self.dim_head
        qkv = self.to_qkv(x).view(b, l, h, w, 3, m, d).permute(4, 0, 2, 3, 5, 1, 6)  # [3, B, H, W, M, L, d]
        q, k, v = qkv.unbind(0)
        scores = torch.matmul(q, k.transpose(-1, -2)) * self.scale  # [B, H, W, M, L, L]
        attn = _masked_softmax(scores, mask[:, :, :, None, None, :])
        out = torch.matmul(attn, v)  # [B, H, W, M, L, d]
        out = out.permute(0, 4, 1, 2, 3, 5).reshape(b, l, h, w, m * d)
        return self.to_out(out)
