"""Probability tables for entropy coding the code indices (order-0 and a context model).

Tables are integer frequencies: every row has ``K`` entries >= 1 that sum to exactly
``2**precision``. The coder turns a row into probabilities ``freq / 2**precision``
(float64, exact), so a sender and a receiver with the same integer tables use the same
model bit for bit. Pure numpy; the coder itself is in :mod:`.entropy`.

Context model (optional). For the symbol of stage ``s`` at pixel ``(r, c)`` of a packet:

* ``prev`` = the code of stage ``s - 1`` at the same pixel when that stage is in the same
  packet, else ``K`` ("unavailable", e.g. stage 0 or the first stage of a packet);
* ``up`` = the code of stage ``s`` at ``(r - 1, c)`` when ``r > 0`` inside the packet's
  tile, else ``K``.

The left neighbour is not used, so a receiver decodes a whole row at once. A context row
is keyed ``(stage, prev, up)`` where ``prev`` or ``up`` may be ``-1`` (any); a symbol
uses the most specific row that exists: ``(s, prev, up)``, else ``(s, prev, -1)``, else
``(s, -1, up)``, else the stage's order-0 row. Rare contexts therefore fall back to
coarser ones, and an empty context set is exactly order-0.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from .shapes import axis_length

DEFAULT_PRECISION = 24
MAX_PRECISION = 24
MAX_CONTEXT_CODEBOOK_SIZE = 1024
MAX_CONTEXT_ROWS = 1 << 16
ANY = -1


def quantize_probabilities(probabilities: np.ndarray, precision: int = DEFAULT_PRECISION) -> np.ndarray:
    """Integer frequencies >= 1 summing to ``2**precision`` in each row (largest remainders).

    Args:
        probabilities: [..., K] non-negative finite weights (rows need not sum to one,
            but each row must have a positive sum).
        precision: bits of the fixed-point probabilities, ``K <= 2**precision``.

    Returns:
        [..., K] uint32. Deterministic: ties go to the lower symbol.
    """
    weights = np.asarray(probabilities, dtype=np.float64)
    if weights.ndim < 1 or weights.shape[-1] < 2:
        raise ValueError(f"need at least 2 symbols, got shape {weights.shape}")
    if not np.all(np.isfinite(weights)) or np.any(weights < 0):
        raise ValueError("probabilities must be finite and non-negative")
    sums = weights.sum(axis=-1, keepdims=True)
    if np.any(sums <= 0):
        raise ValueError("every row of probabilities needs a positive sum")
    size = weights.shape[-1]
    total = 1 << precision
    if size > total:
        raise ValueError(f"{size} symbols do not fit {precision}-bit frequencies")
    scaled = weights / sums * (total - size)
    base = np.floor(scaled)
    freqs = base.astype(np.int64) + 1
    remainder = total - freqs.sum(axis=-1)
    fraction = (scaled - base).reshape(-1, size)
    flat = freqs.reshape(-1, size)
    for row, extra in enumerate(remainder.reshape(-1)):
        if extra:
            order = np.argsort(-fraction[row], kind="stable")[: int(extra)]
            flat[row, order] += 1
    return flat.reshape(weights.shape).astype(np.uint32)


@dataclass(frozen=True, eq=False)
class EntropyTables:
    """Per-stage probability tables shipped with the codebooks.

    Attributes:
        freqs: [n_q, K] uint32 order-0 frequencies, each >= 1, rows summing to ``2**precision``.
        precision: 8..24 bits.
        context_keys: [R, 3] int32 ``(stage, prev, up)`` rows, sorted and unique; ``prev``
            and ``up`` in ``-1..K`` (``-1`` = any, ``K`` = unavailable), never both ``-1``.
            ``None`` means no context model; R = 0 is a context model whose every symbol
            falls back to order-0.
        context_freqs: [R, K] uint32 frequencies of the context rows.

    Raises ``ValueError`` on any inconsistency (the file loader turns it into
    ``CodebookFileError``).
    """

    freqs: np.ndarray
    precision: int = DEFAULT_PRECISION
    context_keys: np.ndarray | None = None
    context_freqs: np.ndarray | None = None

    def __post_init__(self) -> None:
        freqs = np.ascontiguousarray(self.freqs)
        if freqs.ndim != 2 or freqs.shape[0] < 1 or freqs.shape[1] < 2:
            raise ValueError(f"freqs must have shape [n_q, K] with K >= 2, got {freqs.shape}")
        if freqs.dtype.kind not in "ui":
            raise ValueError(f"freqs must be integers, got {freqs.dtype}")
        if not isinstance(self.precision, int) or not 8 <= self.precision <= MAX_PRECISION:
            raise ValueError(f"precision must be an integer in 8..{MAX_PRECISION}, got {self.precision!r}")
        num_stages, size = freqs.shape
        if num_stages > 255 or size > (1 << 16) or size & (size - 1):
            raise ValueError(f"(n_q, K) = {freqs.shape}: need n_q <= 255 and K a power of two <= 65536")
        _check_rows(freqs, self.precision, "freqs")
        object.__setattr__(self, "freqs", freqs.astype(np.uint32))
        keys, rows = self.context_keys, self.context_freqs
        if (keys is None) != (rows is None):
            raise ValueError("context_keys and context_freqs go together")
        if keys is None:
            return
        keys = np.ascontiguousarray(keys)
        rows = np.ascontiguousarray(rows)
        if size > MAX_CONTEXT_CODEBOOK_SIZE:
            raise ValueError(f"the context model supports K <= {MAX_CONTEXT_CODEBOOK_SIZE}, got {size}")
        if keys.ndim != 2 or keys.shape[1] != 3 or keys.dtype.kind not in "ui":
            raise ValueError(f"context_keys must be integers of shape [R, 3], got {keys.dtype} {keys.shape}")
        if rows.ndim != 2 or rows.shape != (keys.shape[0], size) or rows.dtype.kind not in "ui":
            raise ValueError(f"context_freqs must be integers of shape [{keys.shape[0]}, {size}], got {rows.shape}")
        if keys.shape[0] > MAX_CONTEXT_ROWS:
            raise ValueError(f"at most {MAX_CONTEXT_ROWS} context rows, got {keys.shape[0]}")
        keys = keys.astype(np.int64)
        stage, prev, up = keys[:, 0], keys[:, 1], keys[:, 2]
        if np.any((stage < 0) | (stage >= num_stages)):
            raise ValueError("context_keys: stage out of range")
        if np.any((prev < ANY) | (prev > size) | (up < ANY) | (up > size)):
            raise ValueError(f"context_keys: prev and up must be in -1..{size}")
        if np.any((prev == ANY) & (up == ANY)):
            raise ValueError("context_keys: (stage, -1, -1) is the order-0 row, not a context")
        order = np.lexsort((up, prev, stage))
        if not np.array_equal(order, np.arange(len(keys))) or np.any(np.all(keys[1:] == keys[:-1], axis=1)):
            raise ValueError("context_keys must be sorted by (stage, prev, up) and unique")
        _check_rows(rows, self.precision, "context_freqs")
        object.__setattr__(self, "context_keys", keys.astype(np.int32))
        object.__setattr__(self, "context_freqs", rows.astype(np.uint32))

    # ------------------------------------------------------------------ shape
    num_stages = axis_length("freqs", 0, "n_q, the number of stages.")
    codebook_size = axis_length("freqs", 1, "K, codes per stage.")

    @property
    def has_context(self) -> bool:
        return self.context_keys is not None

    @property
    def num_context_rows(self) -> int:
        return 0 if self.context_keys is None else int(self.context_keys.shape[0])

    # ---------------------------------------------------------------- identity
    def canonical_bytes(self) -> bytes:
        """The tables as bytes, for fingerprints: precision, has-context (0/1) and R as
        uint32, then the arrays (all little-endian)."""
        parts = [
            np.array([self.precision, int(self.has_context), self.num_context_rows], dtype="<u4").tobytes(),
            self.freqs.astype("<u4").tobytes(),
        ]
        if self.has_context:
            parts.append(self.context_keys.astype("<i4").tobytes())
            parts.append(self.context_freqs.astype("<u4").tobytes())
        return b"".join(parts)

    def equals(self, other: EntropyTables | None) -> bool:
        return other is not None and self.canonical_bytes() == other.canonical_bytes()

    # ----------------------------------------------------------------- models
    @cached_property
    def order0_probabilities(self) -> np.ndarray:
        """[n_q, K] float64, exactly ``freqs / 2**precision``."""
        return self.freqs.astype(np.float64) / float(1 << self.precision)

    @cached_property
    def _context_models(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """Per stage: (row map [K+1, K+1] intp indexed [prev, up], probabilities [R_s + 1, K])."""
        size = self.codebook_size
        scale = float(1 << self.precision)
        models = []
        for stage in range(self.num_stages):
            if self.has_context:
                selected = np.flatnonzero(self.context_keys[:, 0] == stage)
                keys = self.context_keys[selected].astype(np.int64)
                rows = self.context_freqs[selected]
            else:
                keys = np.zeros((0, 3), dtype=np.int64)
                rows = np.zeros((0, size), dtype=np.uint32)
            order0_row = len(keys)
            row_map = np.full((size + 1, size + 1), order0_row, dtype=np.intp)
            for local, (_, prev, up) in enumerate(keys):  # coarse first, specific last
                if prev == ANY:
                    row_map[:, up] = local
            for local, (_, prev, up) in enumerate(keys):
                if up == ANY:
                    row_map[prev, :] = local
            for local, (_, prev, up) in enumerate(keys):
                if prev != ANY and up != ANY:
                    row_map[prev, up] = local
            probabilities = np.vstack([rows, self.freqs[stage : stage + 1]]).astype(np.float64) / scale
            models.append((row_map, probabilities))
        return models

    def context_model(self, stage: int) -> tuple[np.ndarray, np.ndarray]:
        """(row map [K+1, K+1] indexed [prev, up], row probabilities [R_s + 1, K]) of a stage."""
        return self._context_models[stage]

    # ------------------------------------------------------------- statistics
    def entropy_bits(self) -> np.ndarray:
        """[n_q] entropy of each stage's order-0 table, bits per symbol."""
        p = self.order0_probabilities
        return -(p * np.log2(p)).sum(axis=1)

    def code_length_bits(self, indices: np.ndarray, stage_start: int = 0, context: bool = False) -> float:
        """Ideal code length in bits of ``indices`` [ns, h, w] (stages ``stage_start..``) under
        these tables: ``sum -log2 q(symbol | context)``. The coded size is within a few
        words of it."""
        indices = np.asarray(indices, dtype=np.int64)
        total = 0.0
        for local, stage in enumerate(range(stage_start, stage_start + indices.shape[0])):
            if context:
                row_map, probabilities = self.context_model(stage)
                rows = row_map[context_inputs(indices, local, self.codebook_size)]
                q = probabilities[rows, indices[local]]
            else:
                q = self.order0_probabilities[stage][indices[local]]
            total += float(-np.log2(q).sum())
        return total

    def summary(self) -> list[dict[str, float]]:
        """One row per stage: table entropy (bits), share of the most probable code, context rows."""
        p = self.order0_probabilities
        entropy = self.entropy_bits()
        rows = []
        for stage in range(self.num_stages):
            count = 0 if not self.has_context else int((self.context_keys[:, 0] == stage).sum())
            rows.append({
                "stage": stage,
                "entropy_bits": float(entropy[stage]),
                "top_code": int(p[stage].argmax()),
                "top_code_probability": float(p[stage].max()),
                "context_rows": count,
            })
        return rows


def _check_rows(rows: np.ndarray, precision: int, name: str) -> None:
    if rows.size and (int(rows.min()) < 1 or int(rows.max()) > (1 << precision)):
        raise ValueError(f"{name}: every frequency must be in 1..2**precision")
    sums = rows.astype(np.int64).sum(axis=1)
    if np.any(sums != (1 << precision)):
        raise ValueError(f"{name}: every row must sum to 2**{precision}")


def context_inputs(indices: np.ndarray, local_stage: int, codebook_size: int) -> tuple[np.ndarray, np.ndarray]:
    """(prev, up) [h, w] of stage ``local_stage`` of a packet's indices [ns, h, w]."""
    current = indices[local_stage]
    if local_stage > 0:
        prev = indices[local_stage - 1]
    else:
        prev = np.full_like(current, codebook_size)
    up = np.empty_like(current)
    up[0] = codebook_size
    up[1:] = current[:-1]
    return prev, up


# --------------------------------------------------------------------- fitting
class _SparseCounter:
    """Counts of int64 keys, merged in sorted arrays (memory ~ distinct keys)."""

    def __init__(self) -> None:
        self.keys = np.zeros(0, dtype=np.int64)
        self.counts = np.zeros(0, dtype=np.int64)

    def add(self, keys: np.ndarray) -> None:
        new_keys, new_counts = np.unique(keys, return_counts=True)
        merged = np.concatenate([self.keys, new_keys])
        weights = np.concatenate([self.counts, new_counts])
        self.keys, inverse = np.unique(merged, return_inverse=True)
        self.counts = np.bincount(inverse, weights=weights, minlength=len(self.keys)).astype(np.int64)


def _as_index_maps(data: object) -> Iterable[np.ndarray]:
    """Yield [n_q, H, W] arrays from one map, a batch [N, n_q, H, W] or an iterable of those."""
    if hasattr(data, "__array__") or isinstance(data, np.ndarray):
        items: Iterable[object] = [data]
    else:
        items = data  # type: ignore[assignment]
    for item in items:
        if hasattr(item, "detach"):
            item = item.detach().cpu().numpy()  # a torch tensor
        array = np.asarray(item)
        if array.ndim == 3:
            yield array
        elif array.ndim == 4:
            yield from array
        else:
            raise ValueError(f"index maps must be [n_q, H, W] or [N, n_q, H, W], got shape {array.shape}")


def fit_tables(
    data: object,
    codebook_size: int,
    num_stages: int,
    smoothing: float = 0.5,
    *,
    context: bool = False,
    precision: int = DEFAULT_PRECISION,
    min_context_count: int | None = None,
    max_contexts: int = 256,
    context_prior: float = 8.0,
) -> EntropyTables:
    """Learn per-stage tables from code usage.

    Args:
        data: usage counts [n_q, K] (pixels per code, e.g. :func:`code_usage` or the
            quantizer's EMA counts; order-0 only), or index maps: one [n_q, H, W], a batch
            [N, n_q, H, W] (numpy or torch), or an iterable of those.
        codebook_size: K.
        num_stages: n_q.
        smoothing: additive pseudo-count per code for the order-0 tables (0.5 is the
            Krichevsky-Trofimov estimator); > 0 keeps every code encodable.
        context: also fit the context model (needs index maps, K <= 1024).
        precision: bits of the integer frequencies (8..24).
        min_context_count: a context gets its own row only if it occurs at least this
            often (default ``max(32, 2 K)``); rarer contexts fall back.
        max_contexts: at most this many context rows per stage, the ones with the largest
            estimated gain ``count * KL(context || order-0)``; a row is kept only if that
            gain exceeds its description cost ``(K - 1) / 2 * log2(count)`` bits (MDL).
        context_prior: strength of the order-0 prior in each context row:
            ``q = (counts + context_prior * p_order0) / (n + context_prior)``.

    Returns:
        :class:`EntropyTables`.
    """
    if smoothing <= 0 or context_prior <= 0:
        raise ValueError("smoothing and context_prior must be > 0")
    if codebook_size < 2 or num_stages < 1:
        raise ValueError("need codebook_size >= 2 and num_stages >= 1")
    array = _as_array(data)
    if array is not None and array.ndim == 2:
        if context:
            raise ValueError("the context model needs index maps, not usage counts")
        usage = _usage_counts(array, num_stages, codebook_size)
        return EntropyTables(quantize_probabilities(_smoothed(usage, smoothing), precision), precision)
    if context and codebook_size > MAX_CONTEXT_CODEBOOK_SIZE:
        raise ValueError(f"the context model supports K <= {MAX_CONTEXT_CODEBOOK_SIZE}, got {codebook_size}")
    usage, counters = _count_codes(array if array is not None else data, codebook_size, num_stages, context)
    order0 = _smoothed(usage, smoothing)
    freqs = quantize_probabilities(order0, precision)
    if not context:
        return EntropyTables(freqs, precision)
    min_count = max(32, 2 * codebook_size) if min_context_count is None else max(1, int(min_context_count))
    keys, rows = _choose_contexts(counters, order0, min_count, max_contexts, context_prior)
    context_freqs = quantize_probabilities(rows, precision) if len(rows) else rows.astype(np.uint32)
    return EntropyTables(freqs, precision, context_keys=keys, context_freqs=context_freqs)


def _as_array(data: object) -> np.ndarray | None:
    """``data`` as a numpy array if it is one (or a torch tensor, moved to the CPU), else None."""
    if hasattr(data, "detach"):
        return data.detach().cpu().numpy()  # type: ignore[union-attr]
    if hasattr(data, "__array__"):
        return np.asarray(data)
    return None


def _usage_counts(array: np.ndarray, num_stages: int, codebook_size: int) -> np.ndarray:
    """Checked usage counts [n_q, K] float64 (finite, >= 0)."""
    usage = np.asarray(array, dtype=np.float64)
    if usage.shape != (num_stages, codebook_size):
        raise ValueError(f"usage counts must have shape [{num_stages}, {codebook_size}], got {usage.shape}")
    if not np.all(np.isfinite(usage)) or np.any(usage < 0):
        raise ValueError("usage counts must be finite and >= 0")
    return usage


def _smoothed(usage: np.ndarray, smoothing: float) -> np.ndarray:
    """Probabilities [n_q, K] from counts [n_q, K] with ``smoothing`` added to every count."""
    return (usage + smoothing) / (usage.sum(axis=1, keepdims=True) + usage.shape[1] * smoothing)


def _count_codes(
    data: object, codebook_size: int, num_stages: int, context: bool
) -> tuple[np.ndarray, list[_SparseCounter]]:
    """(usage [n_q, K] int64, per stage the counts of (prev, up, symbol) keys when ``context``)
    of index maps (see :func:`_as_index_maps`)."""
    size = codebook_size
    usage = np.zeros((num_stages, size), dtype=np.int64)
    counters = [_SparseCounter() for _ in range(num_stages)] if context else []
    for index_map in _as_index_maps(data):
        if index_map.shape[0] != num_stages:
            raise ValueError(f"index map has {index_map.shape[0]} stages, expected {num_stages}")
        index_map = index_map.astype(np.int64, copy=False)
        if index_map.size and (index_map.min() < 0 or index_map.max() >= size):
            raise ValueError(f"indices out of range [0, {size})")
        for stage in range(num_stages):
            usage[stage] += np.bincount(index_map[stage].ravel(), minlength=size)
            if context:
                prev, up = context_inputs(index_map, stage, size)
                keys = (prev * (size + 1) + up) * size + index_map[stage]
                counters[stage].add(keys.ravel())
    return usage, counters


def _choose_contexts(
    counters: list[_SparseCounter], order0: np.ndarray, min_count: int, max_contexts: int, context_prior: float
) -> tuple[np.ndarray, np.ndarray]:
    """(keys [R, 3] int32 sorted by (stage, prev, up), probabilities [R, K]) of the context
    rows: per stage the ``max_contexts`` candidates with the largest gain."""
    size = order0.shape[1]
    keys, rows = [], []
    for stage, counter in enumerate(counters):
        candidates = _context_candidates(counter, order0[stage], size, min_count, context_prior)
        candidates.sort(key=lambda c: (-c[0], c[1], c[2]))
        chosen = sorted([c for c in candidates[:max_contexts] if c[0] > 0], key=lambda c: (c[1], c[2]))
        keys += [(stage, key_prev, key_up) for _, key_prev, key_up, _ in chosen]
        rows += [q for *_, q in chosen]
    return np.array(keys, dtype=np.int32).reshape(-1, 3), np.array(rows, dtype=np.float64).reshape(-1, size)


def _context_candidates(
    counter: _SparseCounter, order0: np.ndarray, size: int, min_count: int, context_prior: float
) -> list[tuple[float, int, int, np.ndarray]]:
    """(gain in bits, prev key, up key, smoothed row [K]) of each context of one stage that
    occurs at least ``min_count`` times and saves more than its description costs.

    Contexts are ``(prev, up)``, ``(prev, any)`` and ``(any, up)``; ``order0`` [K] is the
    stage's order-0 row, the prior of every context row.
    """
    symbols = counter.keys % size
    pair = counter.keys // size
    prev, up = pair // (size + 1), pair % (size + 1)
    any_key = np.full_like(prev, ANY)
    candidates: list[tuple[float, int, int, np.ndarray]] = []
    for key_prev, key_up in ((prev, up), (prev, any_key), (any_key, up)):
        key = (key_prev + 1) * (size + 2) + (key_up + 1)
        unique, inverse = np.unique(key, return_inverse=True)
        hist = np.zeros((len(unique), size), dtype=np.float64)
        np.add.at(hist, (inverse, symbols), counter.counts)
        totals = hist.sum(axis=1)
        for row in np.flatnonzero(totals >= min_count):
            counts = hist[row]
            q = (counts + context_prior * order0) / (totals[row] + context_prior)
            p_hat = counts / totals[row]
            nz = p_hat > 0
            gain = float(totals[row] * (p_hat[nz] * np.log2(p_hat[nz] / order0[nz])).sum())
            # MDL: keep a row only if it saves more than describing it costs,
            # (K - 1) / 2 * log2(n) bits; pure noise gains ~ (K - 1) / (2 ln 2) bits.
            if gain > 0.5 * (size - 1) * math.log2(max(totals[row], 2.0)):
                candidates.append((gain, int(unique[row] // (size + 2)) - 1, int(unique[row] % (size + 2)) - 1, q))
    return candidates


def order0_entropy_bits(indices: np.ndarray, codebook_size: int) -> float:
    """Empirical order-0 entropy, summed over stages, of index maps [n_q, H, W] (bits in all)."""
    indices = np.asarray(indices, dtype=np.int64)
    total = 0.0
    for stage in indices.reshape(indices.shape[0], -1):
        counts = np.bincount(stage, minlength=codebook_size).astype(np.float64)
        counts = counts[counts > 0]
        total += float(-(counts * np.log2(counts / counts.sum())).sum())
    return total
