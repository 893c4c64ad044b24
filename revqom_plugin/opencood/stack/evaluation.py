"""OpenCOOD's evaluation on either API: the ground-truth range.

At test time OpenCOOD's post-processor keeps ground truth inside the module constant
``opencood.data_utils.datasets.GT_RANGE`` ([-140, -40, -3, 140, 40, 1] m, OPV2V's
benchmark range), not inside the hypes' range, while ``EarlyFusionDataset`` filters with
``cav_lidar_range``. On any other grid (the synthetic configs' +-48 m square)
intermediate and late fusion would then be scored on boxes the model cannot see, and
differently from early fusion / no collaboration. :func:`evaluation_gt_range` scores
every method on the hypes' range.
"""

from __future__ import annotations

import threading
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from typing import Any

_LOCK = threading.RLock()


@contextmanager
def evaluation_gt_range(hypes: Mapping[str, Any]) -> Iterator[list[float]]:
    """Within the block, OpenCOOD scores against ``postprocess.gt_range`` of ``hypes``
    (default ``preprocess.cav_lidar_range``; [x_min, y_min, z_min, x_max, y_max, z_max]
    in metres) instead of its hard-coded ``GT_RANGE``; restored afterwards.

    ``GT_RANGE`` is changed in place (the post-processor imports it on every call), so
    the hypes' range applies to every method alike. Yields the range used.
    """
    from opencood.data_utils import datasets

    post = hypes.get("postprocess", {})
    wanted = [float(v) for v in post.get("gt_range") or hypes["preprocess"]["cav_lidar_range"]]
    if len(wanted) != 6:
        raise ValueError(f"postprocess.gt_range must have 6 numbers, got {wanted}")
    with _LOCK:
        saved = list(datasets.GT_RANGE)
        datasets.GT_RANGE[:] = wanted
        try:
            yield wanted
        finally:
            datasets.GT_RANGE[:] = saved
