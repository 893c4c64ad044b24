"""A learned context model of the code indices, in exact integer arithmetic (numpy only).

For the symbol of stage ``s`` at pixel ``(r, c)`` of a map, a small convolutional network
predicts a probability row over the ``K`` codes from

* every code of the earlier stages ``0..s-1`` in a 5 x 5 window around the pixel (a
  receiver decodes stage by stage, so it knows them all, below and right included), and
* the codes of stage ``s`` in the ``R`` rows above, columns ``c-(C-1)/2..c+(C-1)/2`` (so a
  receiver decodes a whole row at once, as with the tabled context model of :mod:`.tables`).
  The window ``R x C`` is the network's own (the shape of its ``above`` layer, the same for
  every stage): 4 x 9 by default since release 24, 2 x 5 in the files of releases 22-23.

Per stage: an embedding ``[K, E]`` of the codes; for ``s > 0`` a 5 x 5 convolution of the
earlier stages' embeddings (``E s`` channels) to ``h`` channels, a ReLU and a 3 x 3
convolution; an ``R x C`` convolution of the rows above (``E`` to ``h``); their sum, a ReLU, a 1 x 1
convolution, a ReLU and a 1 x 1 convolution to ``K`` logits. Zero padding at the map's
edges, so any ``h x w`` (a tile, a map) is coded the same way.

Sender and receiver must derive the same integer frequencies bit for bit, so the network
runs in integers: activations are fixed-point with ``activation_bits`` fractional bits,
weights are integers of at most :data:`MAX_WEIGHT` in magnitude with a per-layer shift.
The arithmetic is done in float64 arrays holding integers: every product and partial sum
stays below ``2**53``, so matrix products are exact whatever the BLAS and its summation
order. A layer's accumulator is divided by ``2**shift`` and floored; activations are
clipped to ``+-2**20``. The logits become integer weights through :attr:`exp_table` (steps
of 1/16 nat below the largest logit) and then frequencies summing to ``2**precision``.
"""

from __future__ import annotations

import functools
import hashlib
import threading
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import cached_property
from typing import TypeVar

import numpy as np
from threadpoolctl import ThreadpoolController

#: Largest magnitude of an integer weight or embedding entry.
MAX_WEIGHT = (1 << 12) - 1
#: Largest magnitude of an integer bias.
MAX_BIAS = 1 << 40
#: Activations are clipped to this magnitude (fixed point).
MAX_ACTIVATION = 1 << 20
#: Logit steps per nat of the exponential table.
EXP_STEPS_PER_NAT = 16
PRECISION = 24
MAX_CODEBOOK_SIZE = 1024
MAX_STAGES = 8
MAX_HIDDEN = 256
MAX_EMBED = 64
#: Elements of a layer's input patches computed at once (bounds temporaries to 32 MiB).
_CHUNK_ELEMENTS = 1 << 22
#: Whole-map frequency arrays a network remembers (:meth:`ContextNetwork.map_frequencies`):
#: a sender trying three stage prefixes of one map needs three; 2 MiB each for 64 x 64 x 64.
_REMEMBERED_MAPS = 6

PREV_KERNEL = 5
MIX_KERNEL = 3
#: Bounds of the window of rows above (rows ``R``, odd columns ``C``): with them every
#: layer's products stay exact (``in * R * C * MAX_ACTIVATION * MAX_WEIGHT < 2**53``).
MAX_ABOVE_ROWS, MAX_ABOVE_COLUMNS = 8, 15

_Result = TypeVar("_Result")


@functools.cache
def _blas_threads() -> ThreadpoolController:
    """numpy's BLAS thread pools (found once)."""
    return ThreadpoolController()


def _one_blas_thread(method: Callable[..., _Result]) -> Callable[..., _Result]:
    """Run ``method`` with numpy's BLAS on one thread. The network's products are small (a
    row of a map at a time on the receiver), and on a machine whose cores are busy
    OpenBLAS's spinning worker threads made them 50 times slower (11.4 s against 0.21 s
    to decode a 64 x 64 map beside an evaluation on 2 cores); the results are the same
    integers either way."""

    @functools.wraps(method)
    def limited(*args: object, **kwargs: object) -> _Result:
        with _blas_threads().limit(limits=1, user_api="blas"):
            return method(*args, **kwargs)

    return limited


@dataclass(frozen=True, eq=False)
class IntegerLayer:
    """One convolution in integers: ``floor((x * weight + bias) / 2**shift)``.

    Attributes:
        weight: [out, in, kh, kw] integers, ``|w| <= MAX_WEIGHT``.
        bias: [out] integers at the accumulator's scale, ``|b| <= MAX_BIAS``.
        shift: 0..30, the weight's fractional bits.
    """

    weight: np.ndarray
    bias: np.ndarray
    shift: int

    def __post_init__(self) -> None:
        weight, bias = np.asarray(self.weight), np.asarray(self.bias)
        if weight.ndim != 4 or bias.shape != (weight.shape[0],):
            raise ValueError(f"layer weight [out, in, kh, kw] and bias [out] expected, got {weight.shape} {bias.shape}")
        _check_integers(weight, MAX_WEIGHT, "layer weight")
        _check_integers(bias, MAX_BIAS, "layer bias")
        if not isinstance(self.shift, int) or not 0 <= self.shift <= 30:
            raise ValueError(f"layer shift must be an integer in 0..30, got {self.shift!r}")
        object.__setattr__(self, "weight", weight.astype(np.int64))
        object.__setattr__(self, "bias", bias.astype(np.int64))

    @cached_property
    def matrix(self) -> np.ndarray:
        """[in * kh * kw, out] float64 (integers), the layer as a matrix on flattened patches."""
        return self.weight.reshape(self.weight.shape[0], -1).T.astype(np.float64)

    @cached_property
    def offset(self) -> np.ndarray:
        """[out] float64 (integers), the bias as added to the accumulator."""
        return self.bias.astype(np.float64)

    def apply(self, patches: np.ndarray) -> np.ndarray:
        """[..., in * kh * kw] float64 integer patches -> [..., out] floored outputs."""
        accumulator = patches @ self.matrix + self.offset
        return np.clip(np.floor(accumulator / float(1 << self.shift)), -MAX_ACTIVATION, MAX_ACTIVATION)


@dataclass(frozen=True, eq=False)
class StageNetwork:
    """The integer network of one stage ``s`` (see the module docstring).

    Attributes:
        embedding: [K, E] integers.
        earlier: the 5 x 5 convolution of the earlier stages (``E s`` -> h), None for stage 0.
        mix: the 3 x 3 convolution after it (h -> h), None for stage 0.
        above: the R x C convolution of the rows above (E -> h).
        hidden: the 1 x 1 convolution h -> h.
        logits: the 1 x 1 convolution h -> K.
    """

    embedding: np.ndarray
    earlier: IntegerLayer | None
    mix: IntegerLayer | None
    above: IntegerLayer
    hidden: IntegerLayer
    logits: IntegerLayer

    def layers(self) -> dict[str, IntegerLayer]:
        named = {"above": self.above, "hidden": self.hidden, "logits": self.logits}
        if self.earlier is not None and self.mix is not None:
            named.update(earlier=self.earlier, mix=self.mix)
        return named


@dataclass(frozen=True, eq=False)
class ContextNetwork:
    """A learned context model for ``n_q`` stages of ``K`` codes.

    Attributes:
        stages: one :class:`StageNetwork` per stage.
        exp_table: [L] integers in ``1..2**30``, non-increasing: the weight of a code whose
            logit is ``i / 16`` nat below the row's largest (``i >= L - 1`` uses the last).
        activation_bits: fractional bits of the activations (4..16).
        precision: bits of the frequencies (24).

    Raises ``ValueError`` on any inconsistency of shapes or ranges.
    """

    stages: tuple[StageNetwork, ...]
    exp_table: np.ndarray
    activation_bits: int

    precision: int = PRECISION
    _remembered: OrderedDict = field(default_factory=OrderedDict, init=False, repr=False)
    _remembered_lock: threading.Lock = field(default_factory=threading.Lock, init=False, repr=False)

    def __post_init__(self) -> None:
        if not 1 <= len(self.stages) <= MAX_STAGES:
            raise ValueError(f"a context network has 1..{MAX_STAGES} stages, got {len(self.stages)}")
        size, embed = np.shape(self.stages[0].embedding)
        hidden_size = self.stages[0].hidden.weight.shape[0]
        window = tuple(self.stages[0].above.weight.shape[2:])
        if not 2 <= size <= MAX_CODEBOOK_SIZE or size & (size - 1):
            raise ValueError(f"K must be a power of two in 2..{MAX_CODEBOOK_SIZE}, got {size}")
        if not 1 <= embed <= MAX_EMBED or not 1 <= hidden_size <= MAX_HIDDEN:
            raise ValueError(f"embedding width 1..{MAX_EMBED} and hidden width 1..{MAX_HIDDEN} expected")
        check_above_window(window)
        for stage, network in enumerate(self.stages):
            _check_stage(network, stage, size, embed, hidden_size, window)
        table = np.asarray(self.exp_table)
        _check_integers(table, 1 << 30, "exp_table")
        if table.ndim != 1 or not 2 <= len(table) <= 4096 or table.min() < 1 or np.any(np.diff(table) > 0):
            raise ValueError("exp_table must be 2..4096 non-increasing integers in 1..2**30")
        object.__setattr__(self, "exp_table", table.astype(np.int64))
        if not isinstance(self.activation_bits, int) or not 4 <= self.activation_bits <= 16:
            raise ValueError(f"activation_bits must be an integer in 4..16, got {self.activation_bits!r}")
        if self.precision != PRECISION:
            raise ValueError(f"precision must be {PRECISION}, got {self.precision!r}")

    # ------------------------------------------------------------------ shape
    @property
    def num_stages(self) -> int:
        return len(self.stages)

    @property
    def codebook_size(self) -> int:
        return int(self.stages[0].embedding.shape[0])

    @property
    def embed_dim(self) -> int:
        return int(self.stages[0].embedding.shape[1])

    @property
    def hidden_dim(self) -> int:
        return int(self.stages[0].hidden.weight.shape[0])

    @property
    def above_window(self) -> tuple[int, int]:
        """(R, C): the rows above a pixel and the columns around it that its stage's codes
        are predicted from."""
        rows, columns = self.stages[0].above.weight.shape[2:]
        return int(rows), int(columns)

    # --------------------------------------------------------------- identity
    def tensors(self) -> dict[str, np.ndarray]:
        """Every array by name (``stage{s}.embedding``, ``stage{s}.{layer}.weight|bias``,
        ``exp_table``; int64), the file's tensors."""
        named: dict[str, np.ndarray] = {"exp_table": self.exp_table}
        for stage, network in enumerate(self.stages):
            named[f"stage{stage}.embedding"] = network.embedding
            for layer_name, layer in network.layers().items():
                named[f"stage{stage}.{layer_name}.weight"] = layer.weight
                named[f"stage{stage}.{layer_name}.bias"] = layer.bias
        return named

    def shifts(self) -> dict[str, int]:
        """Each layer's shift by name ``stage{s}.{layer}``."""
        return {f"stage{stage}.{name}": layer.shift
                for stage, network in enumerate(self.stages) for name, layer in network.layers().items()}

    @cached_property
    def digest(self) -> bytes:
        """16 bytes of SHA-256 over the shapes, shifts and integer arrays (little-endian int64)."""
        digest = hashlib.sha256(b"revqom-context-network-v1")
        digest.update(np.array([self.activation_bits, self.precision], dtype="<i8").tobytes())
        for name, value in sorted(self.shifts().items()):
            digest.update(f"{name}={value};".encode())
        for name, array in sorted(self.tensors().items()):
            digest.update(f"{name}{list(array.shape)}".encode())
            digest.update(np.ascontiguousarray(array, dtype="<i8").tobytes())
        return digest.digest()[:16]

    # ----------------------------------------------------------------- models
    @_one_blas_thread
    def earlier_features(self, indices: np.ndarray, stage: int) -> np.ndarray | None:
        """[h, w, hidden] float64 integers: the earlier stages' part of stage ``stage``'s
        pre-activation (None for stage 0), from ``indices`` [>= stage, h, w]."""
        network = self.stages[stage]
        if network.earlier is None or network.mix is None:
            return None
        embedded = np.concatenate([self._embed(network, indices[j]) for j in range(stage)], axis=-1)
        features = np.maximum(_convolve(embedded, network.earlier, PREV_KERNEL // 2, PREV_KERNEL // 2), 0)
        return _convolve(features, network.mix, MIX_KERNEL // 2, MIX_KERNEL // 2)

    @_one_blas_thread
    def frequencies(self, current: np.ndarray, earlier: np.ndarray | None, stage: int,
                    rows: slice | None = None) -> np.ndarray:
        """Integer frequencies [rows, w, K] (int64, each >= 1, summing to ``2**precision``).

        Args:
            current: [h, w] codes of stage ``stage``; only the rows above ``rows`` are read.
            earlier: :meth:`earlier_features` of this stage.
            rows: which rows (default all); a receiver asks for one row at a time.
        """
        network = self.stages[stage]
        height, width = current.shape
        rows = rows or slice(0, height)
        start, stop = rows.start, rows.stop
        above_rows, above_columns = self.above_window
        embedded = self._embed(network, current[max(0, start - above_rows): max(0, stop - 1)])
        padded = np.zeros((stop - start + above_rows - 1, width + above_columns - 1, embedded.shape[-1]))
        top = above_rows - min(start, above_rows)
        padded[top: top + embedded.shape[0], above_columns // 2: above_columns // 2 + width] = embedded
        pre = _valid_convolution(padded, network.above)
        if earlier is not None:
            pre = pre + earlier[start:stop]
        activations = np.maximum(pre, 0)
        activations = np.maximum(network.hidden.apply(activations), 0)
        return self._frequencies(network.logits.apply(activations))

    def map_frequencies(self, indices: np.ndarray, stage: int) -> np.ndarray:
        """The frequencies [h, w, K] a sender codes stage ``stage`` of ``indices`` [>= stage + 1,
        h, w] (a whole map or tile) with: :meth:`frequencies` of every row, read-only.

        They depend only on stages ``0..stage``, so they are remembered (keyed by those codes,
        for the last few maps): a sender that tries several stage prefixes of one map under a
        byte budget, or measures a map's prefixes and ideal code length, computes each stage
        once.
        """
        codes = np.ascontiguousarray(np.asarray(indices)[: stage + 1], dtype=np.int64)
        key = (stage, codes.shape, codes.tobytes())
        with self._remembered_lock:
            if key in self._remembered:
                self._remembered.move_to_end(key)
                return self._remembered[key]
        freqs = self.frequencies(codes[stage], self.earlier_features(codes, stage), stage)
        freqs.flags.writeable = False
        with self._remembered_lock:
            self._remembered[key] = freqs
            while len(self._remembered) > _REMEMBERED_MAPS:
                self._remembered.popitem(last=False)
        return freqs

    def code_length_bits(self, indices: np.ndarray) -> np.ndarray:
        """[ns] ideal code length in bits of each stage of ``indices`` [ns, h, w] (stages
        ``0..ns-1``): ``sum -log2 q(symbol | context)``; the coded size is within a few words
        of their sum (as :meth:`~.tables.EntropyTables.code_length_bits` for the tables)."""
        indices = np.asarray(indices, dtype=np.intp)
        lengths = np.empty(indices.shape[0])
        for stage in range(indices.shape[0]):
            freqs = self.map_frequencies(indices, stage)
            chosen = np.take_along_axis(freqs, indices[stage][..., None], -1)
            lengths[stage] = float(-np.log2(chosen / float(1 << self.precision)).sum())
        return lengths

    def _embed(self, network: StageNetwork, codes: np.ndarray) -> np.ndarray:
        return network.embedding[np.asarray(codes, dtype=np.intp)].astype(np.float64)

    def _frequencies(self, logits: np.ndarray) -> np.ndarray:
        """[..., K] integer logits -> [..., K] int64 frequencies summing to ``2**precision``."""
        below = logits.max(axis=-1, keepdims=True) - logits  # >= 0, fixed point
        steps = np.floor(below * (EXP_STEPS_PER_NAT / float(1 << self.activation_bits))).astype(np.int64)
        weights = self.exp_table[np.minimum(steps, len(self.exp_table) - 1)]
        total = 1 << self.precision
        size = weights.shape[-1]
        freqs = 1 + weights * (total - size) // weights.sum(axis=-1, keepdims=True)
        flat = freqs.reshape(-1, size)  # the remainder (< K) goes to the first most probable code
        flat[np.arange(len(flat)), weights.reshape(-1, size).argmax(axis=-1)] += total - flat.sum(axis=-1)
        return freqs


def exp_table(length: int = 24 * EXP_STEPS_PER_NAT) -> np.ndarray:
    """The default :attr:`ContextNetwork.exp_table`: ``max(1, round(2**30 exp(-i / 16)))``.

    Computed once by the writer and stored in the network's file, so a receiver never
    depends on its own ``exp``."""
    steps = np.arange(length, dtype=np.float64) / EXP_STEPS_PER_NAT
    return np.maximum(1, np.round(np.exp(-steps) * (1 << 30))).astype(np.int64)


def check_above_window(window: tuple[int, ...]) -> None:
    """Raise ValueError unless ``window`` (R, C) is a window of rows above a network can read:
    1..MAX_ABOVE_ROWS rows by an odd 1..MAX_ABOVE_COLUMNS columns."""
    if len(window) != 2 or not 1 <= window[0] <= MAX_ABOVE_ROWS or not 1 <= window[1] <= MAX_ABOVE_COLUMNS \
            or window[1] % 2 == 0:
        raise ValueError(f"the window of rows above (above_window) must be 1..{MAX_ABOVE_ROWS} rows by an odd "
                         f"1..{MAX_ABOVE_COLUMNS} columns, got {list(window)}")


def _check_integers(array: np.ndarray, bound: int, name: str) -> None:
    if array.dtype.kind not in "iu":
        raise ValueError(f"{name} must be integers, got {array.dtype}")
    if array.size and int(np.abs(array.astype(np.int64)).max()) > bound:
        raise ValueError(f"{name}: magnitudes must be <= {bound}")


def _check_stage(network: StageNetwork, stage: int, size: int, embed: int, hidden: int,
                 window: tuple[int, ...]) -> None:
    """Shapes of stage ``stage``'s network for K = ``size``, E = ``embed``, h = ``hidden``
    and the window of rows above ``window`` (R, C)."""
    embedding = np.asarray(network.embedding)
    _check_integers(embedding, MAX_WEIGHT, f"stage {stage} embedding")
    if embedding.shape != (size, embed):
        raise ValueError(f"stage {stage}: embedding must be [{size}, {embed}], got {embedding.shape}")
    object.__setattr__(network, "embedding", embedding.astype(np.int64))
    expected = {
        "above": (hidden, embed, *window),
        "hidden": (hidden, hidden, 1, 1),
        "logits": (size, hidden, 1, 1),
    }
    if stage > 0:
        expected.update(earlier=(hidden, embed * stage, PREV_KERNEL, PREV_KERNEL), mix=(hidden, hidden, MIX_KERNEL, MIX_KERNEL))
    layers = network.layers()
    if set(layers) != set(expected) or (stage == 0 and (network.earlier is not None or network.mix is not None)):
        raise ValueError(f"stage {stage}: layers {sorted(expected)} expected")
    for name, shape in expected.items():
        if layers[name].weight.shape != shape:
            raise ValueError(f"stage {stage}: {name} weight must be {list(shape)}, got {list(layers[name].weight.shape)}")


def _convolve(features: np.ndarray, layer: IntegerLayer, pad_rows: int, pad_columns: int) -> np.ndarray:
    """Zero-padded 'same' convolution of [h, w, in] features -> [h, w, out]."""
    padded = np.pad(features, ((pad_rows, pad_rows), (pad_columns, pad_columns), (0, 0)))
    return _valid_convolution(padded, layer)


def _valid_convolution(padded: np.ndarray, layer: IntegerLayer) -> np.ndarray:
    """'Valid' convolution of [H, W, in] -> [H - kh + 1, W - kw + 1, out], in row pieces."""
    _, _, kernel_rows, kernel_columns = layer.weight.shape
    height, width = padded.shape[0] - kernel_rows + 1, padded.shape[1] - kernel_columns + 1
    windows = np.lib.stride_tricks.sliding_window_view(padded, (kernel_rows, kernel_columns), axis=(0, 1))
    per_row = max(1, width * windows.shape[2] * kernel_rows * kernel_columns)
    chunk = max(1, _CHUNK_ELEMENTS // per_row)
    out = np.empty((height, width, layer.weight.shape[0]))
    for start in range(0, height, chunk):
        piece = windows[start: start + chunk]  # [r, w, in, kh, kw], the weight's layout
        out[start: start + chunk] = layer.apply(piece.reshape(piece.shape[0], width, -1))
    return out
