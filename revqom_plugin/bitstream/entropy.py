"""ANS entropy coding of code indices with ``constriction`` (order-0 or context model).

The payload of an entropy-coded packet is the compressed data of one
``constriction.stream.stack.AnsCoder`` (32-bit words, 24-bit probabilities) as
little-endian uint32 words. Symbols are decoded stage by stage (the packet's first stage
first), each stage row by row, each row left to right; the encoder pushes them in the
reverse order. Models are ``constriction.stream.model.Categorical(probabilities,
perfect=False)`` with the exact float64 probabilities ``freq / 2**precision`` of the
shipped :class:`~.tables.EntropyTables`.

``constriction`` is imported on first use, so fixed-rate messages work without it.
"""

from __future__ import annotations

import numpy as np

from .errors import CorruptMessageError
from .tables import EntropyTables, context_inputs

# Rows x K probability entries built at once when encoding with the context model.
_CHUNK_ELEMENTS = 1 << 20


def _constriction():
    try:
        import constriction
    except ImportError as error:  # pragma: no cover - depends on the environment
        raise ImportError(
            "entropy-coded ReVQom messages need the 'constriction' package (pip install constriction)"
        ) from error
    return constriction


class _Models:
    """constriction models of one :class:`EntropyTables`, cached on the tables object."""

    def __init__(self, tables: EntropyTables) -> None:
        model = _constriction().stream.model
        self.order0 = [model.Categorical(p, perfect=False) for p in tables.order0_probabilities]
        self.family = model.Categorical(perfect=False)


def _models(tables: EntropyTables) -> _Models:
    cached = tables.__dict__.get("_ans_models")
    if cached is None:
        cached = _Models(tables)
        tables.__dict__["_ans_models"] = cached
    return cached


def encode_indices(indices: np.ndarray, tables: EntropyTables, stage_start: int = 0, context: bool = False) -> bytes:
    """ANS-encode one packet's indices [ns, h, w] (stages ``stage_start..``) to bytes.

    Raises:
        ValueError: indices out of range, or stages beyond the tables, or no context model.
    """
    indices = np.asarray(indices)
    if indices.ndim != 3 or 0 in indices.shape:
        raise ValueError(f"indices must have shape [ns, h, w] with no zero size, got {indices.shape}")
    size = tables.codebook_size
    if stage_start < 0 or stage_start + indices.shape[0] > tables.num_stages:
        raise ValueError(f"stages {stage_start}..{stage_start + indices.shape[0] - 1} exceed the tables' {tables.num_stages}")
    if indices.min() < 0 or indices.max() >= size:
        raise ValueError(f"indices out of range [0, {size})")
    if context and not tables.has_context:
        raise ValueError("these tables have no context model")
    indices = indices.astype(np.int32)
    models = _models(tables)
    coder = _constriction().stream.stack.AnsCoder()
    height, width = indices.shape[1:]
    for local in reversed(range(indices.shape[0])):
        stage = stage_start + local
        if not context:
            coder.encode_reverse(np.ascontiguousarray(indices[local].ravel()), models.order0[stage])
            continue
        row_map, probabilities = tables.context_model(stage)
        prev, up = context_inputs(indices.astype(np.int64), local, size)
        rows = row_map[prev, up]
        chunk = max(1, _CHUNK_ELEMENTS // (width * size))
        for start in reversed(range(0, height, chunk)):
            stop = min(height, start + chunk)
            symbols = np.ascontiguousarray(indices[local, start:stop].ravel())
            coder.encode_reverse(symbols, models.family, probabilities[rows[start:stop].ravel()])
    words = np.asarray(coder.get_compressed(), dtype=np.uint32)
    return words.astype("<u4").tobytes()


def decode_indices(
    payload: bytes,
    tables: EntropyTables,
    stage_start: int,
    num_stages: int,
    height: int,
    width: int,
    context: bool = False,
) -> np.ndarray:
    """Inverse of :func:`encode_indices`: [num_stages, height, width] int64.

    The caller has checked the sizes against its limits. Any defect of the payload raises
    :class:`CorruptMessageError`: a length that is not whole words, a zero last word
    (never produced by ANS), or data left over after the last symbol.
    """
    if len(payload) % 4:
        raise CorruptMessageError(f"entropy-coded payload of {len(payload)} bytes is not whole 32-bit words")
    words = np.frombuffer(payload, dtype="<u4").astype(np.uint32)
    constriction = _constriction()
    models = _models(tables)
    out = np.empty((num_stages, height, width), dtype=np.int64)
    try:
        coder = constriction.stream.stack.AnsCoder(words)
        for local in range(num_stages):
            stage = stage_start + local
            if not context:
                out[local] = coder.decode(models.order0[stage], height * width).reshape(height, width)
                continue
            row_map, probabilities = tables.context_model(stage)
            size = tables.codebook_size
            prev_rows = out[local - 1] if local > 0 else None
            up = np.full(width, size, dtype=np.int64)
            prev = np.full(width, size, dtype=np.int64)
            for row in range(height):
                if prev_rows is not None:
                    prev = prev_rows[row]
                symbols = coder.decode(models.family, probabilities[row_map[prev, up]])
                out[local, row] = symbols
                up = out[local, row]
        empty = coder.is_empty()
    except Exception as error:  # constriction raises ValueError (and maybe others) on bad data
        raise CorruptMessageError(f"entropy-coded payload cannot be decoded ({error})") from error
    if not empty:
        raise CorruptMessageError("entropy-coded payload has data left after the last symbol")
    if out.size and (out.min() < 0 or out.max() >= tables.codebook_size):  # pragma: no cover - defensive
        raise CorruptMessageError("decoded symbol out of range")
    return out


def coder_canary(tables: EntropyTables) -> str:
    """Hex SHA-256 (first 16 bytes) of fixed test streams coded with ``tables``.

    Written into codebook files with tables and checked on load: a receiver whose
    ``constriction`` build quantizes probabilities differently from the writer's would
    otherwise decode valid-looking garbage (the CRC only protects the bytes). The test
    streams are, per stage, 251 symbols ``(31 i + 7 s) mod K`` coded order-0, and with a
    context model an 8 x 8 map of those symbols coded with it.
    """
    import hashlib

    digest = hashlib.sha256(b"revqom-ans-canary-v1")
    size = tables.codebook_size
    for stage in range(tables.num_stages):
        symbols = (31 * np.arange(251) + 7 * stage) % size
        digest.update(encode_indices(symbols.reshape(1, 1, -1), tables, stage))
    if tables.has_context:
        grid = (31 * np.arange(tables.num_stages * 64) + 5) % size
        digest.update(encode_indices(grid.reshape(tables.num_stages, 8, 8), tables, 0, context=True))
    return digest.hexdigest()[:32]
