"""Receiver-side codebook synchronization: named codebook versions, lookup by fingerprint.

A receiver keeps every codebook version it may meet (e.g. the current and the previous
release during a rollout) in a :class:`CodebookRegistry`. Each message names its
codebooks by fingerprint (16 bytes, or the first 8 in a tile); the registry finds the
matching version, and a message made with unknown codebooks is refused with
:class:`CodebookMismatchError` naming the received fingerprint and the receiver's active one.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np

from .codebook_file import load_codebooks
from .codebook_set import FINGERPRINT_PREFIX_BYTES, CodebookSet
from .context_network_file import with_context_network_file
from .errors import CodebookMismatchError
from .fingerprint import FINGERPRINT_BYTES
from .message import decode_message
from .tables import EntropyTables


@dataclass(frozen=True)
class RegistryEntry:
    """One named codebook version."""

    name: str
    codebooks: CodebookSet
    metadata: dict[str, str] = field(default_factory=dict)

    @property
    def fingerprint(self) -> bytes:
        return self.codebooks.fingerprint


class CodebookRegistry:
    """Named codebook versions (name -> codebooks + tables + fingerprint).

    ``resolve(fingerprint)`` is what decoders call (:func:`decode_message`,
    :class:`~.tiles.TileAssembler`), so a registry can stand wherever a single
    :class:`CodebookSet` can.
    """

    def __init__(self) -> None:
        self._entries: dict[str, RegistryEntry] = {}
        self._active: str | None = None

    # ------------------------------------------------------------------ editing
    def add(
        self,
        name: str,
        codebooks: CodebookSet | np.ndarray,
        tables: EntropyTables | None = None,
        metadata: dict[str, str] | None = None,
        *,
        activate: bool = True,
        replace: bool = False,
    ) -> bytes:
        """Register a version under ``name``; returns its fingerprint.

        Raises:
            ValueError: ``name`` already holds other codebooks (unless ``replace``), or
                8-byte fingerprint prefixes of two different versions collide.
        """
        if not isinstance(name, str) or not name:
            raise ValueError("a codebook version needs a non-empty name")
        code_set = codebooks if isinstance(codebooks, CodebookSet) else CodebookSet(codebooks, tables)
        if isinstance(codebooks, CodebookSet) and tables is not None:
            code_set = codebooks.with_tables(tables)
        old = self._entries.get(name)
        if old is not None and old.fingerprint != code_set.fingerprint and not replace:
            raise ValueError(
                f"codebook version {name!r} already holds {old.fingerprint.hex()}, not {code_set.fingerprint.hex()}"
            )
        prefix = code_set.fingerprint[:FINGERPRINT_PREFIX_BYTES]
        for other in self._entries.values():
            if other.name != name and other.fingerprint != code_set.fingerprint and (
                other.fingerprint[:FINGERPRINT_PREFIX_BYTES] == prefix
            ):
                raise ValueError(f"fingerprint prefix {prefix.hex()} of {name!r} collides with {other.name!r}")
        self._entries[name] = RegistryEntry(name, code_set, dict(metadata or {}))
        if activate or self._active is None:
            self._active = name
        return code_set.fingerprint

    def add_file(self, path: str | os.PathLike, name: str | None = None,
                 context_network: str | os.PathLike | None = None, **options: bool) -> bytes:
        """Register a codebook file (verified on load), with the context-network file
        ``context_network`` fitted on its codebooks if given
        (:func:`~.context_network_file.with_context_network_file`); the name defaults to
        the codebook file's metadata ``name`` entry, else its file name without extension."""
        loaded = load_codebooks(path)
        code_set = loaded.codebook_set
        if context_network is not None:
            code_set = with_context_network_file(code_set, context_network)
        if name is None:
            name = loaded.metadata.get("name") or os.path.splitext(os.path.basename(os.fspath(path)))[0]
        return self.add(name, code_set, metadata=loaded.metadata, **options)

    def remove(self, name: str) -> None:
        del self._entries[name]
        if self._active == name:
            self._active = next(reversed(self._entries), None) if self._entries else None

    def activate(self, name: str) -> None:
        """Make ``name`` the version this receiver reports as its own (and a sender would use)."""
        if name not in self._entries:
            raise KeyError(name)
        self._active = name

    # ------------------------------------------------------------------- lookup
    @property
    def active(self) -> RegistryEntry | None:
        return None if self._active is None else self._entries[self._active]

    def get(self, name: str) -> RegistryEntry:
        return self._entries[name]

    def names(self) -> list[str]:
        return list(self._entries)

    def __contains__(self, name: object) -> bool:
        return name in self._entries

    def __len__(self) -> int:
        return len(self._entries)

    def __iter__(self) -> Iterator[RegistryEntry]:
        return iter(list(self._entries.values()))

    def find(self, fingerprint: bytes) -> RegistryEntry | None:
        """The entry whose fingerprint is ``fingerprint`` (16 bytes) or starts with it (8 bytes)."""
        fingerprint = bytes(fingerprint)
        if len(fingerprint) not in (FINGERPRINT_BYTES, FINGERPRINT_PREFIX_BYTES):
            return None
        for entry in self._entries.values():
            if entry.fingerprint[: len(fingerprint)] == fingerprint:
                return entry
        return None

    def resolve(self, fingerprint: bytes) -> CodebookSet:
        """The codebook set that made ``fingerprint``.

        Raises:
            CodebookMismatchError: unknown; ``.received`` is the message's fingerprint,
                ``.expected`` the active version's (same length), the text lists the names.
        """
        entry = self.find(fingerprint)
        if entry is None:
            active = self.active
            expected = active.fingerprint[: len(bytes(fingerprint))] if active is not None else b""
            known = ", ".join(f"{e.name}={e.fingerprint.hex()}" for e in self._entries.values()) or "none"
            raise CodebookMismatchError(
                expected=expected, received=bytes(fingerprint), what=f"message (receiver's codebook versions: {known})"
            )
        return entry.codebooks

    def name_of(self, fingerprint: bytes) -> str | None:
        entry = self.find(fingerprint)
        return None if entry is None else entry.name

    def decode(self, data: bytes, **options: object):
        """Decode a version 1 or 2 message made with any registered version."""
        return decode_message(data, codebooks=self, **options)  # type: ignore[arg-type]
