"""Shim ``box_overlaps``: a numpy ``opencood.utils.box_overlaps`` where the Cython one is missing.

Trigger: ``import opencood.utils.box_overlaps`` fails. opencoodx ships the Cython source
``opencood/utils/box_overlaps.pyx`` uncompiled, and
``opencood.data_utils.post_processor.voxel_postprocessor`` imports it, so the
post-processor and every dataset fail to import. A pure-numpy module with the same
``bbox_overlaps`` (and ``bbox_intersections``) is registered in ``sys.modules`` under that
name; nothing is compiled into site-packages. OpenCOOD main after its ``build_ext`` has
the compiled module and is left alone.
"""

from __future__ import annotations

import importlib
import importlib.machinery
import sys
import types
from typing import Any

import numpy as np

from .common import is_ours, mark

#: the module this shim stands in for
MODULE = "opencood.utils.box_overlaps"


def _check_boxes(boxes: Any, query_boxes: Any) -> tuple[np.ndarray, np.ndarray]:
    """Argument checks of the Cython signature ``np.ndarray[float32, ndim=2]`` (x2).

    Returns the first four columns of each. Like the bounds-checked Cython loops, fewer
    than four columns is an ``IndexError`` only for an array that is actually read
    (``query_boxes`` when K > 0, ``boxes`` when N > 0 and K > 0).
    """
    for arr, argname in ((boxes, "boxes"), (query_boxes, "query_boxes")):
        if not isinstance(arr, np.ndarray):
            raise TypeError(f"Argument '{argname}' has incorrect type "
                            f"(expected numpy.ndarray, got {type(arr).__name__})")
        if arr.ndim != 2:
            raise ValueError(f"Buffer has wrong number of dimensions (expected 2, got {arr.ndim})")
        if arr.dtype != np.float32:
            raise ValueError(f"Buffer dtype mismatch, expected 'DTYPE_t' but got '{arr.dtype}'")
    n, k = boxes.shape[0], query_boxes.shape[0]
    if (k > 0 and query_boxes.shape[1] < 4) or (n > 0 and k > 0 and boxes.shape[1] < 4):
        raise IndexError("Out of bounds on buffer access (axis 1)")
    return boxes[:, :4], query_boxes[:, :4]


def _plus_one(diff: np.ndarray) -> np.ndarray:
    """``diff + 1`` as the Cython-3 C code computes it: float32 difference, double sum."""
    return diff.astype(np.float64) + 1.0


def _areas(b: np.ndarray) -> np.ndarray:
    """Box areas ``(x2 - x1 + 1) * (y2 - y1 + 1)`` in double (not yet rounded)."""
    return _plus_one(b[:, 2] - b[:, 0]) * _plus_one(b[:, 3] - b[:, 1])


def _intersections(b: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pairs (n, k) with intersection width and height > 0, and their ``iw * ih`` (float32).

    ``iw``/``ih`` use the +1 (inclusive pixel) convention and are rounded to float32 as
    the C code stores them. Heights are computed only where the width is positive.
    """
    iw = _plus_one(np.minimum(b[:, None, 2], q[None, :, 2])
                   - np.maximum(b[:, None, 0], q[None, :, 0])).astype(np.float32)
    n_idx, k_idx = np.nonzero(iw > 0)
    iw = iw[n_idx, k_idx]
    ih = _plus_one(np.minimum(b[n_idx, 3], q[k_idx, 3])
                   - np.maximum(b[n_idx, 1], q[k_idx, 1])).astype(np.float32)
    keep = ih > 0
    return n_idx[keep], k_idx[keep], iw[keep] * ih[keep]


def _bbox_overlaps(boxes: np.ndarray, query_boxes: np.ndarray) -> np.ndarray:
    """Axis-aligned IoU of ``boxes`` [N, 4] and ``query_boxes`` [K, 4] (x1, y1, x2, y2).

    Same semantics as opencoodx's ``box_overlaps.pyx`` (Fast R-CNN's) compiled with
    Cython 3: both inputs must be 2-D float32 ndarrays (else the same ``TypeError`` /
    ``ValueError`` as the Cython buffer checks; extra columns are ignored), widths and
    heights count ``x2 - x1 + 1`` (inclusive pixel convention), a pair whose
    intersection width or height is ``<= 0`` gets 0, the result is float32 [N, K], and a
    zero union raises ``ZeroDivisionError``. Rounding follows the generated C code
    (``+ 1`` is a double literal there; ``iw``, ``ih``, areas and the union are stored
    as float32, ``iw * ih`` is float32): results are bit-identical to the compiled
    extension except for NaN inputs.
    """
    b, q = _check_boxes(boxes, query_boxes)
    overlaps = np.zeros((b.shape[0], q.shape[0]), dtype=np.float32)
    if overlaps.size == 0:
        return overlaps
    n_idx, k_idx, inter = _intersections(b, q)
    query_area = _areas(q).astype(np.float32)
    union = ((_areas(b)[n_idx] + query_area[k_idx].astype(np.float64))
             - inter.astype(np.float64)).astype(np.float32)
    if np.any(union == 0):
        raise ZeroDivisionError("float division")
    overlaps[n_idx, k_idx] = inter / union
    return overlaps


def _bbox_intersections(boxes: np.ndarray, query_boxes: np.ndarray) -> np.ndarray:
    """Intersection area over each query box's area, [N, K] float32 (the .pyx's other function)."""
    b, q = _check_boxes(boxes, query_boxes)
    out = np.zeros((b.shape[0], q.shape[0]), dtype=np.float32)
    if out.size == 0:
        return out
    n_idx, k_idx, inter = _intersections(b, q)
    query_area = _areas(q).astype(np.float32)[k_idx]
    if np.any(query_area == 0):
        raise ZeroDivisionError("float division")
    out[n_idx, k_idx] = inter / query_area
    return out


mark(_bbox_overlaps, "bbox_overlaps")
mark(_bbox_intersections, "bbox_intersections")


def apply() -> bool:
    """Register the numpy module when ``opencood.utils.box_overlaps`` does not import; True when active."""
    existing = sys.modules.get(MODULE)
    if existing is not None:
        return is_ours(existing)
    try:
        importlib.import_module(MODULE)
        return False  # a compiled extension (OpenCOOD main after build_ext)
    except ImportError:
        pass
    try:
        parent = importlib.import_module("opencood.utils")
    except ImportError:
        return False  # no opencood.utils: nothing imports box_overlaps
    module = types.ModuleType(
        MODULE,
        "numpy stand-in for opencood/utils/box_overlaps.pyx, registered by "
        "revqom_plugin.opencood.shims.box_overlaps (the .pyx ships uncompiled).",
    )
    module.__spec__ = importlib.machinery.ModuleSpec(MODULE, None, origin=__name__)
    module.bbox_overlaps = _bbox_overlaps
    module.bbox_intersections = _bbox_intersections
    mark(module)
    sys.modules[MODULE] = module
    parent.box_overlaps = module
    return True
