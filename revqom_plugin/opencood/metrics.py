"""Average precision through OpenCOOD's own matching, without its pitfalls.

OpenCOOD's ``calculate_ap`` mutates ``result_stat`` (calling it twice is wrong) and
concatenates detections frame by frame, each frame sorted by score, so the AP depends on
frame order. Here matching is OpenCOOD's ``caluclate_tp_fp`` (greedy, BEV polygon IoU),
scores are recorded alongside, and the reported AP sorts all detections globally by
score before OpenCOOD's ``voc_ap`` (VOC all-point interpolation). The per-frame variant
(OpenCOOD's number) is computed on a copy.
"""

from __future__ import annotations

import copy
import math

import numpy as np
import torch

IOU_THRESHOLDS = (0.3, 0.5, 0.7)


class DetectionStats:
    """Accumulates true/false positives per IoU threshold over frames."""

    def __init__(self, iou_thresholds: tuple[float, ...] = IOU_THRESHOLDS) -> None:
        self.iou_thresholds = iou_thresholds
        self.result_stat = {iou: {"tp": [], "fp": [], "gt": 0} for iou in iou_thresholds}
        self.scores: dict[float, list[float]] = {iou: [] for iou in iou_thresholds}
        self.num_frames = 0

    def add_frame(self, pred_box: torch.Tensor | None, pred_score: torch.Tensor | None, gt_box: torch.Tensor) -> None:
        """One frame: predicted corners [P, 8, 3] and scores [P] (or None), GT corners [G, 8, 3]."""
        from opencood.utils.eval_utils import caluclate_tp_fp

        ordered = [] if pred_score is None else np.sort(pred_score.detach().cpu().numpy().ravel())[::-1].tolist()
        for iou in self.iou_thresholds:
            caluclate_tp_fp(pred_box, pred_score, gt_box, self.result_stat, iou)
            self.scores[iou].extend(ordered)
        self.num_frames += 1

    def average_precision(self, iou: float, global_sort: bool = True) -> float:
        """AP at ``iou``; NaN when there is no ground truth. Does not modify the stats."""
        from opencood.utils.eval_utils import calculate_ap, voc_ap

        stat = self.result_stat[iou]
        if stat["gt"] == 0:
            return math.nan
        if not global_sort:
            return float(calculate_ap(copy.deepcopy(self.result_stat), iou)[0])
        order = np.argsort(-np.asarray(self.scores[iou], dtype=np.float64), kind="stable")
        tp = np.cumsum(np.asarray(stat["tp"], dtype=np.float64)[order])
        fp = np.cumsum(np.asarray(stat["fp"], dtype=np.float64)[order])
        recall = (tp / stat["gt"]).tolist()
        precision = (tp / np.maximum(tp + fp, 1e-12)).tolist()
        return float(voc_ap(recall, precision)[0])

    def summary(self) -> dict[str, float]:
        """``ap30``, ``ap50``, ``ap70`` (global sort) and ``*_per_frame`` (OpenCOOD's order)."""
        out: dict[str, float] = {}
        for iou in self.iou_thresholds:
            key = f"ap{round(iou * 100)}"
            out[key] = self.average_precision(iou, global_sort=True)
            out[f"{key}_per_frame"] = self.average_precision(iou, global_sort=False)
        return out
