"""The hypes files shipped with the package (``hypes_yaml/`` of the source tree).

They are package data (``revqom_plugin.hypes_yaml``), found through
:mod:`importlib.resources`, so the tools that use them work from a checkout, an editable
install and an installed wheel alike, from any working directory.
"""

from __future__ import annotations

import importlib.resources
from pathlib import Path

PACKAGE = "revqom_plugin.hypes_yaml"


def shipped_hypes_dir() -> Path:
    """The folder of the shipped hypes files (``synthetic/`` holds the CPU-sized ones)."""
    return Path(str(importlib.resources.files(PACKAGE)))


def shipped_hypes_file(name: str) -> Path:
    """``name`` (e.g. ``synthetic/point_pillar_cobevt.yaml``) among the shipped hypes files.

    Raises:
        FileNotFoundError: no such shipped file (the message lists what there is).
    """
    root = shipped_hypes_dir()
    path = root / name
    if not path.is_file():
        known = sorted(str(p.relative_to(root)) for p in root.rglob("*.yaml"))
        raise FileNotFoundError(f"no shipped hypes file {name!r} in {root}; shipped: {', '.join(known)}")
    return path
