"""Training a learned context model of the code indices (torch), and its integer form.

:class:`ContextNetworkModel` is the float twin of
:class:`revqom_plugin.bitstream.ContextNetwork` (same layers, see
:mod:`revqom_plugin.bitstream.context_network`): it is trained on index maps to minimise
the code length (cross-entropy in bits), then :func:`to_integer_network` rounds it to the
integer network that a sender and a receiver run bit for bit alike::

    model = train_context_network(train_maps, codebook_size=64, steps=600)
    network = to_integer_network(model)
    payload = encode_indices_network(indices, network)
"""

from __future__ import annotations

import math

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn
from tqdm import tqdm

from ..bitstream.context_network import (
    MAX_WEIGHT,
    MIX_KERNEL,
    PREV_KERNEL,
    ContextNetwork,
    IntegerLayer,
    StageNetwork,
    check_above_window,
    exp_table,
)

DEFAULT_ACTIVATION_BITS = 8
#: (R, C), the default window of rows above (release 24; 2 x 5 before): on the best
#: two-stage model's codes (seed 1, stage 0, 600 steps) 1.84 bits per pixel against 1.96.
DEFAULT_ABOVE_WINDOW = (4, 9)


class StageModel(nn.Module):
    """The float network of stage ``stage``: logits [N, K, H, W] of index maps [N, >= stage + 1, H, W]."""

    def __init__(self, stage: int, codebook_size: int, embed_dim: int, hidden_dim: int,
                 above_window: tuple[int, int] = DEFAULT_ABOVE_WINDOW) -> None:
        super().__init__()
        self.stage = stage
        self.above_rows, self.above_columns = above_window
        self.embedding = nn.Embedding(codebook_size, embed_dim)
        self.earlier = nn.Conv2d(embed_dim * stage, hidden_dim, PREV_KERNEL, padding=PREV_KERNEL // 2) if stage else None
        self.mix = nn.Conv2d(hidden_dim, hidden_dim, MIX_KERNEL, padding=MIX_KERNEL // 2) if stage else None
        self.above = nn.Conv2d(embed_dim, hidden_dim, above_window)
        self.hidden = nn.Conv2d(hidden_dim, hidden_dim, 1)
        self.logits = nn.Conv2d(hidden_dim, codebook_size, 1)

    def forward(self, maps: torch.Tensor) -> torch.Tensor:
        height = maps.shape[-2]
        current = self.embedding(maps[:, self.stage]).permute(0, 3, 1, 2)
        side = self.above_columns // 2
        pre = self.above(F.pad(current, (side, side, self.above_rows, 0)))[:, :, :height]
        if self.earlier is not None and self.mix is not None:
            earlier = self.embedding(maps[:, : self.stage]).permute(0, 1, 4, 2, 3).flatten(1, 2)
            pre = pre + self.mix(F.relu(self.earlier(earlier)))
        return self.logits(F.relu(self.hidden(F.relu(pre))))


class ContextNetworkModel(nn.Module):
    """One :class:`StageModel` per stage.

    Args:
        codebook_size: K.
        num_stages: n_q.
        embed_dim: E, the width of the code embeddings (16 in our measurements).
        hidden_dim: h, the width of the hidden layers (64 in our measurements).
        above_window: (R, C), the rows above a pixel and the (odd) columns around it that
            the same stage's codes are read from (R <= 8, C <= 15, as the integer network
            reads them: :func:`~revqom_plugin.bitstream.context_network.check_above_window`).
    """

    def __init__(self, codebook_size: int, num_stages: int, embed_dim: int = 16, hidden_dim: int = 64,
                 above_window: tuple[int, int] = DEFAULT_ABOVE_WINDOW) -> None:
        super().__init__()
        check_above_window(tuple(above_window))
        self.codebook_size = codebook_size
        self.stages = nn.ModuleList(StageModel(s, codebook_size, embed_dim, hidden_dim, tuple(above_window))
                                    for s in range(num_stages))

    def bits(self, maps: torch.Tensor, stage: int) -> torch.Tensor:
        """Code length in bits of stage ``stage`` of ``maps`` [N, n_q, H, W] (long), summed."""
        return F.cross_entropy(self.stages[stage](maps), maps[:, stage], reduction="sum") / math.log(2)


def train_context_network(maps: np.ndarray | torch.Tensor, codebook_size: int, steps: int = 600,
                          batch_size: int = 16, learning_rate: float = 1e-2, embed_dim: int = 16,
                          hidden_dim: int = 64, above_window: tuple[int, int] = DEFAULT_ABOVE_WINDOW,
                          seed: int = 0, progress: bool = True) -> ContextNetworkModel:
    """Fit a :class:`ContextNetworkModel` to index maps [N, n_q, H, W] (Adam, cosine decay).

    Each stage's network is trained alone for ``steps`` steps of ``batch_size`` maps drawn
    at random (seeded by ``seed``); the loss is its code length in bits per pixel. The
    default rate 1e-2 with cosine decay: on the best two-stage model's codes (stage 1,
    300 steps, 100 test frames) it gave 2.08 bits per pixel against 2.24 with 5e-3 and
    2.60 with 2e-3 (2.23 with 2e-3 held constant).
    """
    data = torch.as_tensor(np.asarray(maps), dtype=torch.long)
    if data.ndim != 4 or data.shape[0] < 1:
        raise ValueError(f"maps must be [N, n_q, H, W], got {tuple(data.shape)}")
    if data.min() < 0 or data.max() >= codebook_size:
        raise ValueError(f"indices out of range [0, {codebook_size})")
    generator = torch.Generator().manual_seed(seed)
    torch.manual_seed(seed)
    model = ContextNetworkModel(codebook_size, data.shape[1], embed_dim, hidden_dim, above_window)
    pixels = batch_size * data.shape[2] * data.shape[3]
    for stage in range(data.shape[1]):
        network = model.stages[stage]
        optimizer = torch.optim.Adam(network.parameters(), learning_rate)
        schedule = torch.optim.lr_scheduler.CosineAnnealingLR(optimizer, steps)
        bar = tqdm(range(steps), desc=f"context network stage {stage}", disable=not progress, leave=False)
        for _ in bar:
            batch = data[torch.randint(len(data), (batch_size,), generator=generator)]
            loss = model.bits(batch, stage) / pixels
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            schedule.step()
            bar.set_postfix(bits_per_pixel=f"{loss.item():.2f}")
    return model.eval()


def to_integer_network(model: ContextNetworkModel, activation_bits: int = DEFAULT_ACTIVATION_BITS) -> ContextNetwork:
    """Round a trained model to its integer :class:`ContextNetwork`.

    Embeddings become ``round(e * 2**activation_bits)``; each layer's weights get the
    largest shift ``b`` (0..30) with ``|round(w * 2**b)| <= MAX_WEIGHT`` and its bias
    ``round(bias * 2**(activation_bits + b))``.

    Raises:
        ValueError: an embedding too large for the integer range at ``activation_bits``.
    """
    scale = float(1 << activation_bits)
    stages = []
    with torch.no_grad():
        for stage_model in model.stages:
            embedding = stage_model.embedding.weight.double().numpy() * scale
            if np.abs(embedding).max() > MAX_WEIGHT:
                raise ValueError(f"stage {stage_model.stage}: embedding entries up to {np.abs(embedding).max() / scale:.1f} "
                                 f"exceed {MAX_WEIGHT / scale:.1f} at {activation_bits} activation bits")

            def layer(conv: nn.Conv2d | None) -> IntegerLayer | None:
                return None if conv is None else _integer_layer(conv, activation_bits)

            stages.append(StageNetwork(np.round(embedding).astype(np.int64), layer(stage_model.earlier),
                                       layer(stage_model.mix), layer(stage_model.above),
                                       layer(stage_model.hidden), layer(stage_model.logits)))
    return ContextNetwork(tuple(stages), exp_table(), activation_bits)


def _integer_layer(conv: nn.Conv2d, activation_bits: int) -> IntegerLayer:
    weight = conv.weight.double().numpy()
    largest = max(float(np.abs(weight).max()), 1e-12)
    shift = int(min(30, max(0, math.floor(math.log2(MAX_WEIGHT / largest)))))
    bias = conv.bias.double().numpy() * float(1 << (activation_bits + shift))
    return IntegerLayer(np.round(weight * float(1 << shift)).astype(np.int64), np.round(bias).astype(np.int64), shift)
