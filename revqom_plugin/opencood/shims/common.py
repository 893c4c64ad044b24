"""What every shim shares: the marker on installed objects and the scan of OpenCOOD's sources."""

from __future__ import annotations

import importlib.util
from pathlib import Path
from typing import Any

#: Attribute set on every object a shim installs, so that re-runs recognise them.
MARKER = "_revqom_compat_shim"


def mark(obj: Any, name: str | None = None) -> Any:
    """Set :data:`MARKER` on ``obj`` (and its ``__name__`` / ``__qualname__`` to ``name``); returns it."""
    setattr(obj, MARKER, True)
    if name is not None:
        obj.__name__ = obj.__qualname__ = name
    return obj


def is_ours(obj: Any) -> bool:
    """True for an object a shim installed."""
    return bool(getattr(obj, MARKER, False))


_SOURCES: dict[tuple[str, ...], dict[str, str]] = {}


def opencood_sources() -> dict[str, str]:
    """``{module name: source text}`` of every ``.py`` file of the installed opencood (cached)."""
    spec = importlib.util.find_spec("opencood")
    roots = tuple(spec.submodule_search_locations or ()) if spec is not None else ()
    if roots not in _SOURCES:
        sources = {}
        for root in roots:
            for path in sorted(Path(root).rglob("*.py")):
                parts = list(path.relative_to(root).with_suffix("").parts)
                if parts[-1] == "__init__":
                    parts.pop()
                if not all(p.isidentifier() for p in parts):
                    continue
                try:
                    text = path.read_text(encoding="utf-8", errors="replace")
                except OSError:
                    continue
                sources[".".join(["opencood", *parts])] = text
        _SOURCES[roots] = sources
    return _SOURCES[roots]
