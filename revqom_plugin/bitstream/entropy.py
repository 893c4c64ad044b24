"""ANS entropy coding of code indices with ``constriction`` (order-0, tabled or learned context model).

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

from collections.abc import Callable

import numpy as np

from .context_network import ContextNetwork
from .errors import CorruptMessageError
from .packing import index_dtype
from .tables import EntropyTables, context_inputs

#: Symbols (order-0) or symbols x K probability entries (context model) handed to the
#: coder at once: bounds the temporaries to a few MiB (2 MiB of float64 probabilities).
_CHUNK_ELEMENTS = 1 << 18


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
    """Inverse of :func:`encode_indices`: [num_stages, height, width] of :func:`~.packing.index_dtype`.

    The caller has checked the sizes against its limits. Symbols are popped in pieces of
    at most ``2**18`` probability entries, so memory is the output plus a few MiB
    whatever the declared size. Any defect of the payload raises
    :class:`CorruptMessageError`: a length that is not whole words, a zero last word
    (never produced by ANS), or data left over after the last symbol.
    """
    words = _payload_words(payload)
    models = _models(tables)
    out = np.empty((num_stages, height, width), dtype=index_dtype(tables.codebook_size))

    def pop(coder: object) -> None:
        for local in range(num_stages):
            if context:
                _pop_context_stage(coder, models.family, tables, stage_start, local, out)
            else:
                _pop_order0_stage(coder, models.order0[stage_start + local], out[local].reshape(-1))

    _pop_all(words, pop)
    return out


def _pop_all(words: np.ndarray, pop: Callable[[object], None]) -> None:
    """Run ``pop`` on an ANS coder of ``words``; any coder failure, or data left after it,
    raises :class:`CorruptMessageError`."""
    try:
        coder = _constriction().stream.stack.AnsCoder(words)
        pop(coder)
        empty = coder.is_empty()
    except Exception as error:  # constriction raises ValueError (and maybe others) on bad data
        raise CorruptMessageError(f"entropy-coded payload cannot be decoded ({error})") from error
    if not empty:
        raise CorruptMessageError("entropy-coded payload has data left after the last symbol")


def _pop_order0_stage(coder: object, model: object, out: np.ndarray) -> None:
    """Pop the symbols of one stage into ``out`` [h * w] with the stage's order-0 ``model``."""
    for start in range(0, out.size, _CHUNK_ELEMENTS):
        stop = min(out.size, start + _CHUNK_ELEMENTS)
        out[start:stop] = coder.decode(model, stop - start)  # type: ignore[attr-defined]


def _pop_context_stage(
    coder: object, family: object, tables: EntropyTables, stage_start: int, local: int, out: np.ndarray
) -> None:
    """Pop stage ``local`` of ``out`` [ns, h, w] row by row with the context model (``family``).

    A row's models depend only on the row above and the previous stage, so a row is one
    coder call (pieces of at most ``2**18`` probability entries for very wide rows).
    ``prev`` and ``up`` are converted to intp once per row: indexing with the uint8 output
    directly costs about half as much again per row.
    """
    size = tables.codebook_size
    row_map, probabilities = tables.context_model(stage_start + local)
    width = out.shape[2]
    columns = max(1, _CHUNK_ELEMENTS // size)
    unavailable = np.full(width, size, dtype=np.intp)  # K: no previous stage in the packet, no row above
    up = unavailable
    for row in range(out.shape[1]):
        prev = out[local - 1, row].astype(np.intp) if local > 0 else unavailable
        rows = row_map[prev, up]
        if width <= columns:
            out[local, row] = coder.decode(family, probabilities.take(rows, axis=0))  # type: ignore[attr-defined]
        else:
            _pop_wide_row(coder, family, probabilities, rows, columns, out[local, row])
        up = out[local, row].astype(np.intp)


def _pop_wide_row(
    coder: object, family: object, probabilities: np.ndarray, rows: np.ndarray, columns: int, out: np.ndarray
) -> None:
    """Pop one row ``out`` [w] left to right, ``columns`` symbols (models ``rows``) per call."""
    for start in range(0, out.size, columns):
        piece = slice(start, start + columns)
        out[piece] = coder.decode(family, probabilities.take(rows[piece], axis=0))  # type: ignore[attr-defined]


def encode_indices_network(indices: np.ndarray, network: ContextNetwork) -> bytes:
    """ANS-encode one map's indices [ns, h, w] (stages ``0..ns-1``) with a learned context model.

    Symbols are decoded in the order of :func:`encode_indices`'s context model (stage by
    stage, row by row); each probability row comes from ``network`` (see
    :mod:`.context_network`).

    Raises:
        ValueError: indices out of range, or more stages than the network has.
    """
    indices = np.asarray(indices)
    if indices.ndim != 3 or 0 in indices.shape:
        raise ValueError(f"indices must have shape [ns, h, w] with no zero size, got {indices.shape}")
    if indices.shape[0] > network.num_stages:
        raise ValueError(f"{indices.shape[0]} stages exceed the context network's {network.num_stages}")
    size = network.codebook_size
    if indices.min() < 0 or indices.max() >= size:
        raise ValueError(f"indices out of range [0, {size})")
    indices = indices.astype(np.int32)
    family = _constriction().stream.model.Categorical(perfect=False)
    coder = _constriction().stream.stack.AnsCoder()
    scale = float(1 << network.precision)
    for stage in reversed(range(indices.shape[0])):
        freqs = network.map_frequencies(indices, stage)
        coder.encode_reverse(np.ascontiguousarray(indices[stage].ravel()), family,
                             freqs.reshape(-1, size).astype(np.float64) / scale)
    return np.asarray(coder.get_compressed(), dtype=np.uint32).astype("<u4").tobytes()


def decode_indices_network(payload: bytes, network: ContextNetwork, num_stages: int, height: int,
                           width: int) -> np.ndarray:
    """Inverse of :func:`encode_indices_network`: [num_stages, height, width] of
    :func:`~.packing.index_dtype`; a defective payload raises :class:`CorruptMessageError`
    (as :func:`decode_indices`)."""
    if not 1 <= num_stages <= network.num_stages:
        raise ValueError(f"{num_stages} stages: the context network has 1..{network.num_stages}")
    words = _payload_words(payload)
    family = _constriction().stream.model.Categorical(perfect=False)
    scale = float(1 << network.precision)
    out = np.empty((num_stages, height, width), dtype=index_dtype(network.codebook_size))

    def pop(coder: object) -> None:
        for stage in range(num_stages):
            earlier = network.earlier_features(out, stage)
            for row in range(height):
                freqs = network.frequencies(out[stage], earlier, stage, slice(row, row + 1))
                out[stage, row] = coder.decode(family, freqs[0].astype(np.float64) / scale)  # type: ignore[attr-defined]

    _pop_all(words, pop)
    return out


def _payload_words(payload: bytes) -> np.ndarray:
    """The payload as uint32 words; :class:`CorruptMessageError` unless it is whole words."""
    if len(payload) % 4:
        raise CorruptMessageError(f"entropy-coded payload of {len(payload)} bytes is not whole 32-bit words")
    return np.frombuffer(payload, dtype="<u4").astype(np.uint32)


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
