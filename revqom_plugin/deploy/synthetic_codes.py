"""Synthetic code-index maps for tests and benchmarks of the entropy coder (numpy only).

BEV feature maps of driving scenes are mostly background: after quantization one code
per stage (here code 0) covers ~96-98 % of the pixels. Two generators:

* :func:`iid_map` - every pixel independently background with probability ``p0``
  (all stages 0) or foreground (codes uniform in ``1..K-1`` at every stage);
* :func:`blob_map` - a similar share of foreground, but in rectangular blobs (cars are
  a few pixels wide) of a few object kinds, so neighbours and stages are correlated, as
  in real maps.
"""

from __future__ import annotations

import numpy as np


def iid_map(
    rng: np.random.Generator, codebook_size: int = 64, num_stages: int = 3, height: int = 128, width: int = 128,
    p0: float = 0.97,
) -> np.ndarray:
    """[n_q, H, W] int64: per stage, code 0 with probability ``p0``, else uniform in 1..K-1."""
    background = rng.random((num_stages, height, width)) < p0
    codes = rng.integers(1, codebook_size, size=(num_stages, height, width))
    return np.where(background, 0, codes).astype(np.int64)


def blob_map(
    rng: np.random.Generator, codebook_size: int = 64, num_stages: int = 3, height: int = 128, width: int = 128,
    foreground: float = 0.03, blob: tuple[int, int] = (2, 6), kinds: int = 8, noise: float = 0.25,
    palette_seed: int = 1234,
) -> np.ndarray:
    """[n_q, H, W] int64: background 0 everywhere except ~``foreground`` of the pixels in
    blobs of ``blob[0]..blob[1]`` pixels a side.

    There are ``kinds`` object kinds, each with one code per stage (a fixed palette drawn
    from ``palette_seed``, so maps drawn with different ``rng`` share statistics, as real
    frames of one model do). A blob takes one kind; each of its pixels keeps the kind's
    code at each stage, or with probability ``noise`` takes a random palette code.
    """
    palette = np.random.default_rng(palette_seed).integers(1, codebook_size, size=(num_stages, kinds))
    out = np.zeros((num_stages, height, width), dtype=np.int64)
    mask = np.zeros((height, width), dtype=bool)
    target = foreground * height * width
    while mask.sum() < target:
        bh, bw = rng.integers(blob[0], blob[1] + 1, size=2)
        r, c = rng.integers(0, height - bh + 1), rng.integers(0, width - bw + 1)
        mask[r : r + bh, c : c + bw] = True
        kind = rng.integers(kinds)
        for stage in range(num_stages):
            patch = np.full((bh, bw), palette[stage, kind])
            noisy = rng.random((bh, bw)) < noise
            patch[noisy] = palette[stage, rng.integers(kinds, size=int(noisy.sum()))]
            out[stage, r : r + bh, c : c + bw] = patch
    return out
