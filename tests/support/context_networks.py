"""Code maps with structure a context model can learn, and a small network trained on them."""

from __future__ import annotations

import functools

import numpy as np
import torch

from revqom_plugin.bitstream import ContextNetwork
from revqom_plugin.codec.context_network import train_context_network, to_integer_network

K, N_Q, H, W = 16, 3, 12, 10


def structured_maps(count: int, seed: int = 0, height: int = H, width: int = W) -> np.ndarray:
    """[count, n_q, height, width] codes < K: stage 0 constant down each column (the row
    above predicts it), stage 1 a function of stage 0, stage 2 noise."""
    rng = np.random.default_rng(seed)
    maps = np.empty((count, N_Q, height, width), dtype=np.int64)
    for i in range(count):
        columns = rng.integers(0, K, (1, width))
        maps[i, 0] = np.repeat(columns, height, axis=0)
        maps[i, 1] = (3 * maps[i, 0] + 1) % K
        maps[i, 2] = rng.integers(0, K, (height, width))
    return maps


@functools.cache
def trained_network() -> tuple[torch.nn.Module, ContextNetwork]:
    """(float model, integer network) trained on :func:`structured_maps` (150 steps a
    stage); the same objects on every call. Each stage's network is independent of the
    later ones, so ``dataclasses.replace(network, stages=network.stages[:2])`` is the
    network of the first two stages. Its window of rows above is 2 x 5: the default 4 x 9
    spans most of these 12 x 10 maps and overfits their noise stage (5.3 bits a pixel
    against the 4 of no model)."""
    model = train_context_network(structured_maps(32), K, steps=150, batch_size=8, learning_rate=1e-2, embed_dim=4,
                                  hidden_dim=16, above_window=(2, 5), progress=False)
    return model, to_integer_network(model)
