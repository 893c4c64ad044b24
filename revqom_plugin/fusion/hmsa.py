"""Heterogeneous multi-agent self-attention (V2X-ViT's HMSA), in the style of HGT.

Agents are nodes of two types, vehicle (0) and infrastructure (1), read from the infra
flag of ``prior_encoding``. At every BEV pixel, each agent attends to the other agents at
the same pixel:

* node-type-specific projections: query, key, value and output linear maps are chosen by
  the type of the agent they are applied to;
* edge-type-specific interactions: for the edge ``i <- j`` of type
  ``(type_i, type_j)`` (4 edge types), the score is ``q_i^T W_att[e] k_j / sqrt(d)`` and
  the message is ``W_msg[e] v_j``, with one ``d x d`` matrix per head and edge type;
* a key mask (padding agents, pixels outside a collaborator's warped field of view) sets
  the score to ``-inf``, so masked agents contribute nothing.

OpenCOOD main's ``opencood/models/fuse_modules/hmsa.py`` (class ``HGTCavAttention``)
loops over batch and agents in Python; here the type-specific maps are gathered and the
edge types handled by a one-hot over the (few) edge types, so it is vectorised.
"""

from __future__ import annotations

import math

import torch
from torch import nn


class TypedLinear(nn.Module):
    """A linear map whose weights depend on the node type of each agent.

    Args:
        num_types: number of node types T.
        in_features, out_features: as ``nn.Linear``.
    """

    def __init__(self, num_types: int, in_features: int, out_features: int) -> None:
        super().__init__()
        bound = 1.0 / math.sqrt(in_features)  # nn.Linear's default initialisation
        self.weight = nn.Parameter(torch.empty(num_types, in_features, out_features).uniform_(-bound, bound))
        self.bias = nn.Parameter(torch.empty(num_types, out_features).uniform_(-bound, bound))

    def forward(self, x: torch.Tensor, types: torch.Tensor) -> torch.Tensor:
        """x: [B, L, H, W, in]; types: [B, L] int in [0, T) -> [B, L, H, W, out]."""
        weight = self.weight[types]  # [B, L, in, out]
        bias = self.bias[types][:, :, None, None, :]  # [B, L, 1, 1, out]
        return torch.einsum("blhwc,blco->blhwo", x, weight) + bias


class HGTCavAttention(nn.Module):
    """Heterogeneous attention across agents at each pixel.

    Args:
        dim: channels C in and out.
        heads: attention heads M.
        num_types: node types T (2: vehicle, infrastructure; 1: homogeneous attention).
        dim_head: channels d per head.
        dropout: dropout on the output.
    """

    def __init__(self, dim: int, heads: int, num_types: int = 2, dim_head: int = 64,
                 dropout: float = 0.1) -> None:
        super().__init__()
        if heads < 1 or dim_head < 1 or num_types < 1:
            raise ValueError("heads, dim_head and num_types must be >= 1")
        inner = heads * dim_head
        self.heads = heads
        self.dim_head = dim_head
        self.num_types = num_types
        self.num_relations = num_types * num_types
        self.scale = dim_head ** -0.5
        self.q_proj = TypedLinear(num_types, dim, inner)
        self.k_proj = TypedLinear(num_types, dim, inner)
        self.v_proj = TypedLinear(num_types, dim, inner)
        self.out_proj = TypedLinear(num_types, inner, dim)
        self.relation_att = nn.Parameter(torch.empty(self.num_relations, heads, dim_head, dim_head))
        self.relation_msg = nn.Parameter(torch.empty(self.num_relations, heads, dim_head, dim_head))
        for matrix in (*self.relation_att.view(-1, dim_head, dim_head),
                       *self.relation_msg.view(-1, dim_head, dim_head)):
            nn.init.xavier_uniform_(matrix)
        self.dropout = nn.Dropout(dropout)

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

        q = split_heads(self.q_proj(x, types))
        k = split_heads(self.k_proj(x, types))
        v = split_heads(self.v_proj(x, types))
        # edge type of i <- j, one-hot: [B, R, L, L]
        edge = types[:, :, None] * self.num_types + types[:, None, :]
        edge_onehot = nn.functional.one_hot(edge, r).permute(0, 3, 1, 2).to(x.dtype)
        # keys and values seen through every relation: [B, H, W, R, M, L, d]
        k_rel = torch.einsum("rmpq,bhwmjq->bhwrmjp", self.relation_att, k)
        v_rel = torch.einsum("rmpq,bhwmjq->bhwrmjp", self.relation_msg, v)
        # scores under every relation, then keep the edge's own: [B, H, W, M, L, L]
        scores = torch.einsum("bhwmip,bhwrmjp->bhwrmij", q, k_rel)
        scores = torch.einsum("bhwrmij,brij->bhwmij", scores, edge_onehot) * self.scale
        key_mask = mask[:, :, :, None, None, :]  # [B, H, W, 1, 1, L]
        # a finite minimum instead of -inf: exp() still gives exact zeros for masked keys, and a
        # fully masked row (never the case with the ego present) gives zeros, not NaN gradients
        attn = scores.masked_fill(~key_mask, torch.finfo(scores.dtype).min).softmax(dim=-1)
        attn = attn.masked_fill(~key_mask, 0.0)
        # messages through each edge's own relation
        out = torch.einsum("bhwmij,brij,bhwrmjc->bhwmic", attn, edge_onehot, v_rel)
        out = out.permute(0, 4, 1, 2, 3, 5).reshape(b, l, h, w, m * d)
        return self.dropout(self.out_proj(out, types))
