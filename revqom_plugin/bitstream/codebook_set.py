"""A set of codebooks with optional entropy tables: what sender and receiver must share."""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from .context_network import ContextNetwork
from .errors import CodebookMismatchError, InconsistentMessageError
from .fingerprint import FINGERPRINT_BYTES, codebook_set_fingerprint
from .shapes import CodebookShape
from .tables import EntropyTables

#: Tiled packets carry only this many leading bytes of the fingerprint.
FINGERPRINT_PREFIX_BYTES = 8


@dataclass(frozen=True, eq=False)
class CodebookSet(CodebookShape):
    """Codebooks [n_q, K, dim] float32, optional :class:`EntropyTables` of the same (n_q, K)
    and an optional learned :class:`~.context_network.ContextNetwork` of the same K (for
    up to n_q stages).

    ``fingerprint`` is the version-1 codebook fingerprint when there are neither tables nor
    a network, else the version-2 fingerprint over all three
    (:func:`~.fingerprint.codebook_set_fingerprint`).
    """

    codebooks: np.ndarray
    tables: EntropyTables | None = None
    network: ContextNetwork | None = None

    def __post_init__(self) -> None:
        array = np.array(self.codebooks, dtype=np.float32, order="C", copy=True)  # private, read-only copy
        if array.ndim != 3 or 0 in array.shape:
            raise ValueError(f"codebooks must have shape [n_q, K, dim], got {array.shape}")
        if not np.all(np.isfinite(array)):
            raise ValueError("codebooks contain NaN or infinite values")
        array.setflags(write=False)
        object.__setattr__(self, "codebooks", array)
        if self.tables is not None:
            if not isinstance(self.tables, EntropyTables):
                raise TypeError(f"tables must be EntropyTables, got {type(self.tables).__name__}")
            if (self.tables.num_stages, self.tables.codebook_size) != array.shape[:2]:
                raise ValueError(
                    f"tables are for (n_q, K) = {(self.tables.num_stages, self.tables.codebook_size)}, "
                    f"codebooks are {array.shape[:2]}"
                )
        if self.network is not None:
            if not isinstance(self.network, ContextNetwork):
                raise TypeError(f"network must be a ContextNetwork, got {type(self.network).__name__}")
            if self.network.codebook_size != array.shape[1] or self.network.num_stages > array.shape[0]:
                raise ValueError(
                    f"the context network is for K = {self.network.codebook_size} and {self.network.num_stages} "
                    f"stages, the codebooks have K = {array.shape[1]} and n_q = {array.shape[0]}"
                )

    @cached_property
    def fingerprint(self) -> bytes:
        return codebook_set_fingerprint(self.codebooks, self.tables, self.network)

    def with_tables(self, tables: EntropyTables | None) -> CodebookSet:
        return CodebookSet(self.codebooks, tables, self.network)

    def with_network(self, network: ContextNetwork | None) -> CodebookSet:
        return CodebookSet(self.codebooks, self.tables, network)

    def matches(self, fingerprint: bytes) -> bool:
        """True when ``fingerprint`` is this set's fingerprint or its 8-byte tile prefix."""
        fingerprint = bytes(fingerprint)
        return len(fingerprint) in (FINGERPRINT_BYTES, FINGERPRINT_PREFIX_BYTES) and (
            self.fingerprint[: len(fingerprint)] == fingerprint
        )

    def resolve(self, fingerprint: bytes) -> CodebookSet:
        """This set if it made ``fingerprint`` (full or prefix), else :class:`CodebookMismatchError`."""
        if not self.matches(fingerprint):
            raise CodebookMismatchError(expected=self.fingerprint[: len(fingerprint)] or self.fingerprint,
                                        received=bytes(fingerprint))
        return self

    def decode_sum(self, indices: np.ndarray, stage_counts: np.ndarray | None = None) -> np.ndarray:
        """Sum of codewords in numpy: indices [ns, H, W] (stages from 0) -> [dim, H, W] float32.

        With ``stage_counts`` [H, W], stage ``s`` only counts where ``s < stage_counts``
        (missing entries of ``indices`` may then hold anything, e.g. -1).
        """
        indices = np.asarray(indices)
        total = np.zeros(indices.shape[1:] + (self.dim,), dtype=np.float32)
        for stage in range(indices.shape[0]):
            idx = indices[stage]
            if stage_counts is None:
                total += self.codebooks[stage][idx]
            else:
                use = stage_counts > stage
                total += np.where(use[..., None], self.codebooks[stage][np.where(use, idx, 0)], 0.0)
        return np.moveaxis(total, -1, 0)


def resolve_codebooks(source: object, fingerprint: bytes, shape: tuple[int, int, int]) -> CodebookSet:
    """The codebook set a decoder uses for a message with ``(K, n_q, dim) = shape``.

    ``source`` is a :class:`CodebookSet` (its (K, n_q, dim) is checked first, then the
    fingerprint) or a registry with ``resolve(fingerprint)`` (looked up first).

    Raises:
        InconsistentMessageError: (K, n_q, dim) differ.
        CodebookMismatchError: unknown fingerprint.
    """

    def check(code_set: CodebookSet) -> None:
        own = (code_set.codebook_size, code_set.num_stages, code_set.dim)
        if tuple(shape) != own:
            raise InconsistentMessageError(f"message has (K, n_q, dim) = {tuple(shape)}, codec has {own}")

    if isinstance(source, CodebookSet):
        check(source)
        return source.resolve(fingerprint)
    resolved = source.resolve(fingerprint)  # type: ignore[attr-defined]
    check(resolved)
    return resolved
