"""Shim ``matplotlib_cm_get_cmap``: ``matplotlib.cm.get_cmap`` for OpenCOOD on matplotlib >= 3.9.

Trigger: some ``opencood`` source calls ``cm.get_cmap`` and ``matplotlib.cm`` has no
``get_cmap`` (removed in matplotlib 3.9). ``opencood.visualization.vis_utils`` calls it at
import time and the post-processor imports vis_utils (opencoodx and OpenCOOD main alike),
so 15 modules fail to import without it. ``matplotlib.cm.get_cmap`` is re-added (it adds a
missing name and overrides nothing) with the old semantics: ``name=None`` means
``rcParams['image.cmap']``, a ``Colormap`` is returned as is, ``lut`` resamples, an
unknown name raises ``ValueError``.
"""

from __future__ import annotations

import importlib.util
import re
from typing import Any

from .common import is_ours, mark, opencood_sources


def get_cmap(name: Any = None, lut: int | None = None) -> Any:
    """matplotlib < 3.9 ``cm.get_cmap(name=None, lut=None)`` on today's matplotlib."""
    import matplotlib
    from matplotlib import colors

    if name is None:
        name = matplotlib.rcParams["image.cmap"]
    if isinstance(name, colors.Colormap):
        return name
    if name not in matplotlib.colormaps:
        raise ValueError(f"{name!r} is not a valid value for name; supported values are "
                         f"{', '.join(map(repr, sorted(matplotlib.colormaps)))}")
    cmap = matplotlib.colormaps[name]
    return cmap if lut is None else cmap.resampled(lut)


mark(get_cmap, "get_cmap")


def apply() -> bool:
    """Re-add ``matplotlib.cm.get_cmap`` when OpenCOOD calls it and matplotlib lacks it; True when active."""
    if not any(re.search(r"\bcm\.get_cmap\b", text) for text in opencood_sources().values()):
        return False
    if importlib.util.find_spec("matplotlib") is None:
        return False
    import matplotlib.cm

    existing = getattr(matplotlib.cm, "get_cmap", None)
    if existing is not None:
        return is_ours(existing)
    matplotlib.cm.get_cmap = get_cmap
    return True
