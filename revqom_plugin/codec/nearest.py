"""Exact nearest-codeword search (squared l2), tuned for CPU and GPU."""

from __future__ import annotations

import threading
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import torch

# Rows are scored in chunks of about this many [rows x K] fp32 elements (4 MiB): small
# enough to stay in cache on CPU and to bound memory at large K on any device.
_CHUNK_ELEMENTS = 1 << 20
# On CPU, torch's argmax over the K axis is a scalar loop; numpy's is SIMD. Chunks are
# scored in a small thread pool (torch's GEMM and numpy's argmax release the GIL) once
# K is large enough for that to pay (measured on 2 cores: 1.8x at K=64, 4x at K=256).
_CPU_POOL_MIN_CODES = 32
_pool: ThreadPoolExecutor | None = None
_pool_lock = threading.Lock()


def _cpu_pool() -> ThreadPoolExecutor:
    global _pool
    with _pool_lock:
        if _pool is None:
            _pool = ThreadPoolExecutor(max_workers=max(1, torch.get_num_threads()), thread_name_prefix="revqom-nn")
        return _pool


def nearest_codeword(vectors: torch.Tensor, codebook: torch.Tensor) -> torch.Tensor:
    """Index of the nearest codeword by squared l2 distance.

    ``argmin_k ||v - e_k||^2 = argmax_k (v . e_k - ||e_k||^2 / 2)``: one GEMM plus a bias
    per chunk, no square root, no one-hot, no [M, K] matrix for the whole input.

    Args:
        vectors: [M, D] float32.
        codebook: [K, D] float32, same device.

    Returns:
        [M] int64 indices; ties go to the lowest index (as ``torch.argmax``).
    """
    num_vectors, num_codes = vectors.shape[0], codebook.shape[0]
    bias = -0.5 * (codebook * codebook).sum(dim=1)
    codebook_t = codebook.t()
    rows = max(64, _CHUNK_ELEMENTS // num_codes)
    starts = range(0, num_vectors, rows)
    if vectors.device.type == "cpu" and num_codes >= _CPU_POOL_MIN_CODES and num_vectors > rows:
        out_np = np.empty(num_vectors, dtype=np.int64)

        def score_chunk(start: int) -> None:
            scores = torch.addmm(bias, vectors[start : start + rows], codebook_t)
            out_np[start : start + rows] = scores.numpy().argmax(axis=1)

        list(_cpu_pool().map(score_chunk, starts))
        return torch.from_numpy(out_np)
    out = torch.empty(num_vectors, dtype=torch.long, device=vectors.device)
    for start in starts:
        # max(dim).indices: the first maximal index, as argmax, and faster than argmax on CPU
        out[start : start + rows] = torch.addmm(bias, vectors[start : start + rows], codebook_t).max(dim=1).indices
    return out


def sample_by_weight(weights: torch.Tensor, count: int) -> torch.Tensor:
    """Draw ``count`` row indices with probability proportional to ``weights`` ([M], >= 0).

    Without replacement while enough rows have positive weight; uniform when all weights
    are zero (for example a batch that the codebook already quantizes perfectly).
    """
    weights = weights.clamp(min=0).double()
    positive = int((weights > 0).sum())
    if positive == 0:
        weights = torch.ones_like(weights)
        positive = weights.numel()
    return torch.multinomial(weights, count, replacement=count > positive)
