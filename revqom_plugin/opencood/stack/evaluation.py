"""OpenCOOD's evaluation on either API: matching, AP, ``eval.yaml`` and the ground-truth range.

Differences bridged here, each by feature detection:

* OpenCOOD main's ``caluclate_tp_fp`` appends every frame's detection scores to
  ``result_stat[iou]['score']`` (the dict must hold that list); opencoodx's does not. The
  stats made by :func:`new_result_stat` always hold it, and :func:`add_detections` fills
  it itself when the installed OpenCOOD did not.
* main's ``calculate_ap(result_stat, iou, global_sort_detections)`` can sort all
  detections globally by score; opencoodx's ``calculate_ap(result_stat, iou)`` only keeps
  the per-frame order. :func:`average_precision` uses main's when it takes three
  arguments and the same computation (:func:`global_sort_ap`) on opencoodx.
* ``calculate_ap`` changes the stats in place: it is always given a copy.

Ground-truth range: at test time OpenCOOD's post-processor keeps ground truth inside the
module constant ``opencood.data_utils.datasets.GT_RANGE`` ([-140, -40, -3, 140, 40, 1] m,
OPV2V's benchmark range). :func:`evaluation_gt_range` scores against an explicit
``postprocess.gt_range`` of the hypes when there is one (the synthetic configs set it to
their +-48 m square, so that boxes the model cannot see are not scored), and otherwise
leaves OpenCOOD's own range, so OPV2V numbers compare with published ones.
"""

from __future__ import annotations

import copy
import threading
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from typing import Any

import numpy as np

from ..hypes import HypesError
from .signatures import accepts_positional

#: IoU thresholds of OpenCOOD's evaluation
IOU_THRESHOLDS = (0.3, 0.5, 0.7)

_LOCK = threading.RLock()


def new_result_stat(iou_thresholds: Sequence[float] = IOU_THRESHOLDS) -> dict[float, dict[str, Any]]:
    """OpenCOOD's ``result_stat`` with the ``score`` lists main needs: {iou: {tp, fp, gt, score}}."""
    return {iou: {"tp": [], "fp": [], "gt": 0, "score": []} for iou in iou_thresholds}


def add_detections(pred_box: Any, pred_score: Any, gt_box: Any, result_stat: dict, iou: float) -> None:
    """One frame through OpenCOOD's greedy matching (``caluclate_tp_fp``) at ``iou``.

    Args:
        pred_box: predicted corners [P, 8, 3] (or None), pred_score: [P], gt_box: [G, 8, 3].
    """
    from opencood.utils.eval_utils import caluclate_tp_fp

    entry = result_stat[iou]
    before = len(entry["score"])
    caluclate_tp_fp(pred_box, pred_score, gt_box, result_stat, iou)
    if pred_box is not None and len(entry["score"]) == before:  # opencoodx records no scores
        scores = np.asarray(pred_score.detach().cpu() if hasattr(pred_score, "detach") else pred_score).ravel()
        entry["score"] += scores[np.argsort(-scores)].tolist()


def global_sort_ap(tp: Sequence[int], fp: Sequence[int], scores: Sequence[float], num_gt: int) -> float:
    """VOC all-point AP (OpenCOOD's ``voc_ap``) of detections sorted globally by score, as
    OpenCOOD main's ``calculate_ap(..., global_sort_detections=True)`` computes it."""
    from opencood.utils.eval_utils import voc_ap

    order = np.argsort(-np.asarray(scores, dtype=np.float64))
    tp_c = np.cumsum(np.asarray(tp, dtype=np.float64)[order])
    fp_c = np.cumsum(np.asarray(fp, dtype=np.float64)[order])
    recall = (tp_c / num_gt).tolist()
    precision = (tp_c / np.maximum(tp_c + fp_c, 1e-12)).tolist()
    return float(voc_ap(recall, precision)[0])


def average_precision(result_stat: dict, iou: float, global_sort: bool) -> tuple[float, list, list]:
    """(AP, interpolated recall, interpolated precision) at ``iou``, OpenCOOD's numbers;
    ``result_stat`` is not changed. Needs at least one ground-truth box."""
    from opencood.utils.eval_utils import calculate_ap

    if result_stat[iou]["gt"] == 0:
        raise ValueError(f"no ground-truth box at IoU {iou}: AP is undefined")
    if accepts_positional(calculate_ap, 3):  # OpenCOOD main
        ap, mrec, mpre = calculate_ap(copy.deepcopy(result_stat), iou, global_sort)
    elif not global_sort:
        ap, mrec, mpre = calculate_ap(copy.deepcopy(result_stat), iou)
    else:
        entry = result_stat[iou]
        order = np.argsort(-np.asarray(entry["score"], dtype=np.float64))
        stat = {iou: {"tp": np.asarray(entry["tp"])[order].tolist(), "fp": np.asarray(entry["fp"])[order].tolist(),
                      "gt": entry["gt"]}}
        ap, mrec, mpre = calculate_ap(stat, iou)
    return float(ap), list(mrec), list(mpre)


def opencood_eval_results(result_stat: dict, global_sort: bool = False) -> dict[str, Any]:
    """What OpenCOOD's ``eval_final_results`` writes to ``eval.yaml``, with its keys
    (``ap30``, ``ap_50``, ``ap_70``, ``mpre_50``, ``mrec_50``, ``mpre_70``, ``mrec_70``),
    plus ``ap_30`` (the same as ``ap30``, for scripts that expect the uniform name).
    Per-frame order by default, as OpenCOOD reports unless ``--global_sort_detections``."""
    ap_30, _, _ = average_precision(result_stat, 0.3, global_sort)
    ap_50, mrec_50, mpre_50 = average_precision(result_stat, 0.5, global_sort)
    ap_70, mrec_70, mpre_70 = average_precision(result_stat, 0.7, global_sort)
    return {"ap30": ap_30, "ap_30": ap_30, "ap_50": ap_50, "ap_70": ap_70, "mpre_50": mpre_50, "mrec_50": mrec_50,
            "mpre_70": mpre_70, "mrec_70": mrec_70}


@contextmanager
def evaluation_gt_range(hypes: Mapping[str, Any]) -> Iterator[list[float]]:
    """Within the block, OpenCOOD scores against ``postprocess.gt_range`` of ``hypes``
    ([x_min, y_min, z_min, x_max, y_max, z_max] in metres) when the hypes set one, else
    against OpenCOOD's own ``GT_RANGE``; restored afterwards. Yields the range used.

    ``GT_RANGE`` is changed in place (the post-processor imports it on every call), so
    the range applies to every method alike.
    """
    from opencood.data_utils import datasets

    explicit = (hypes.get("postprocess") or {}).get("gt_range")
    with _LOCK:
        saved = list(datasets.GT_RANGE)
        wanted = saved if explicit is None else [float(v) for v in explicit]
        if len(wanted) != 6:
            raise HypesError(f"postprocess.gt_range must have 6 numbers, got {wanted}")
        datasets.GT_RANGE[:] = wanted
        try:
            yield wanted
        finally:
            datasets.GT_RANGE[:] = saved
