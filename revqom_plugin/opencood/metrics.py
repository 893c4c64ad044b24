"""Average precision through OpenCOOD's own matching and AP, on either OpenCOOD API.

Matching is OpenCOOD's ``caluclate_tp_fp`` (greedy, BEV polygon IoU); AP is OpenCOOD's
``calculate_ap`` (VOC all-point interpolation), once with detections sorted globally by
score (``ap30`` ...; the mainstream protocol, main's ``--global_sort_detections``) and
once in OpenCOOD's default per-frame order (``ap30_per_frame`` ...), both on copies
(:mod:`~revqom_plugin.opencood.stack.evaluation` bridges the two APIs).

:class:`SplitDetectionStats` gives AP per visibility subset (objects the ego sees /
objects only collaborators see, :func:`visibility_label`), the other subset's GT boxes
being "don't care" (:func:`match_with_dont_care`).

Both keep every frame's matches (:data:`FrameMatches`), so that the spread of an AP over
test frames is measured by the bootstrap (:func:`bootstrap_ap_interval`, resampling
frames with replacement), and two evaluations on the same frames are compared frame by
frame (:func:`paired_bootstrap_difference`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import torch

from .stack.evaluation import IOU_THRESHOLDS, add_detections, average_precision, global_sort_ap, new_result_stat


#: one frame's matches at one IoU: (tp flags, fp flags, scores of the same detections, GT boxes)
FrameMatches = tuple[list[int], list[int], list[float], int]

#: resamples of the bootstrap intervals in the evaluation summaries
BOOTSTRAP_RESAMPLES = 500
#: resamples computed at once by :func:`resampled_aps` (bounds its memory: block x detections)
RESAMPLE_BLOCK = 64


def _pooled_ap(frames: Sequence[FrameMatches], picks: np.ndarray) -> float:
    tp, fp, score, gt = [], [], [], 0
    for i in picks:
        frame = frames[i]
        tp += frame[0]
        fp += frame[1]
        score += frame[2]
        gt += frame[3]
    return global_sort_ap(tp, fp, score, gt) if gt else math.nan


def resampled_aps(frames: Sequence[FrameMatches], counts: np.ndarray) -> np.ndarray:
    """The global-sort AP of each resample of the test frames, computed at once.

    A resample that draws frame f ``counts[r, f]`` times pools that frame's detections as
    many times. Sorted by score, copies of one detection sit side by side, and VOC's
    all-point AP (OpenCOOD's ``voc_ap``) of such a list equals the AP computed with each
    detection weighted by its count: a run of true-positive copies raises precision along
    the run, so the interpolated precision of each copy is that at the run's end, and
    false-positive copies add no recall. So the cumulative true and false positives are
    weighted sums over one global sort.

    Args:
        frames: every test frame's matches at one IoU.
        counts: [resamples, frames] draws of each frame.

    Returns:
        [resamples] APs; NaN where a resample holds no ground-truth box.
    """
    counts = np.asarray(counts, dtype=np.float64)
    tp = np.fromiter((t for frame in frames for t in frame[0]), dtype=np.float64)
    fp = np.fromiter((f for frame in frames for f in frame[1]), dtype=np.float64)
    scores = np.fromiter((v for frame in frames for v in frame[2]), dtype=np.float64)
    owner = np.repeat(np.arange(len(frames)), [len(frame[0]) for frame in frames])
    gt = np.asarray([frame[3] for frame in frames], dtype=np.float64)
    order = np.argsort(-scores, kind="stable")
    tp, fp, owner = tp[order], fp[order], owner[order]
    aps = np.empty(len(counts))
    for start in range(0, len(counts), RESAMPLE_BLOCK):
        block = counts[start:start + RESAMPLE_BLOCK]
        weights = block[:, owner]
        true_positives = np.cumsum(weights * tp, axis=1)
        false_positives = np.cumsum(weights * fp, axis=1)
        with np.errstate(invalid="ignore", divide="ignore"):
            recall = true_positives / (block @ gt)[:, None]
        precision = true_positives / np.maximum(true_positives + false_positives, 1e-12)
        envelope = np.maximum.accumulate(precision[:, ::-1], axis=1)[:, ::-1]
        recall_steps = np.diff(recall, axis=1, prepend=0.0)
        aps[start:start + RESAMPLE_BLOCK] = (recall_steps * envelope).sum(axis=1)
    aps[counts @ gt == 0] = math.nan
    return aps


def _resample_counts(rng: np.random.Generator, frames: int, resamples: int) -> np.ndarray:
    """[resamples, frames]: how often each frame is drawn in ``resamples`` draws of ``frames``
    frames with replacement."""
    return np.stack([np.bincount(rng.integers(0, frames, frames), minlength=frames) for _ in range(resamples)])


def bootstrap_ap_interval(frames: Sequence[FrameMatches], resamples: int = BOOTSTRAP_RESAMPLES, seed: int = 0,
                          level: float = 0.95) -> tuple[float, float]:
    """Percentile interval of the global-sort AP over test frames resampled with
    replacement (``resamples`` draws of ``len(frames)`` frames, numpy seeded ``seed``).

    Returns (low, high); NaNs when there are no frames or no ground truth.
    """
    if not frames or not sum(frame[3] for frame in frames):
        return math.nan, math.nan
    draws = resampled_aps(frames, _resample_counts(np.random.default_rng(seed), len(frames), resamples))
    low, high = np.nanpercentile(draws, [50 * (1 - level), 50 * (1 + level)])
    return float(low), float(high)


def bootstrap_draws(frames: Sequence[FrameMatches], resamples: int = 1000, seed: int = 0) -> tuple[float, np.ndarray]:
    """The global-sort AP of the test frames and its [resamples] APs on frames resampled with
    replacement (numpy seeded ``seed``): two evaluations of equally many frames are resampled
    alike, so their draws pair (:func:`paired_interval`)."""
    ap = _pooled_ap(frames, np.arange(len(frames)))
    return ap, resampled_aps(frames, _resample_counts(np.random.default_rng(seed), len(frames), resamples))


def paired_interval(a: tuple[float, np.ndarray], b: tuple[float, np.ndarray],
                    level: float = 0.95) -> tuple[float, float, float]:
    """AP(a) - AP(b) from two :func:`bootstrap_draws` of the same frames, and the percentile
    interval of the paired differences. Returns (difference on all frames, low, high)."""
    low, high = np.nanpercentile(a[1] - b[1], [50 * (1 - level), 50 * (1 + level)])
    return float(a[0] - b[0]), float(low), float(high)


def paired_bootstrap_difference(frames_a: Sequence[FrameMatches], frames_b: Sequence[FrameMatches],
                                resamples: int = 1000, seed: int = 0,
                                level: float = 0.95) -> tuple[float, float, float]:
    """AP(a) - AP(b) of two evaluations of the same test frames, and its percentile interval
    when both are recomputed on the same resampled frames (paired bootstrap).

    Returns (difference on all frames, low, high).

    Raises:
        ValueError: the evaluations have different numbers of frames.
    """
    if len(frames_a) != len(frames_b):
        raise ValueError(f"paired bootstrap needs the same frames: {len(frames_a)} against {len(frames_b)}")
    return paired_interval(bootstrap_draws(frames_a, resamples, seed), bootstrap_draws(frames_b, resamples, seed), level)


class DetectionStats:
    """Accumulates OpenCOOD's true/false positives and scores per IoU threshold over frames.

    Attributes:
        frames: per IoU, every frame's :data:`FrameMatches` (for the bootstrap).
    """

    def __init__(self, iou_thresholds: tuple[float, ...] = IOU_THRESHOLDS) -> None:
        self.iou_thresholds = iou_thresholds
        self.result_stat = new_result_stat(iou_thresholds)
        self.frames: dict[float, list[FrameMatches]] = {iou: [] for iou in iou_thresholds}
        self.num_frames = 0

    @property
    def num_gt(self) -> int:
        """Ground-truth boxes seen so far (the same at every threshold)."""
        return int(self.result_stat[self.iou_thresholds[0]]["gt"])

    def add_frame(self, pred_box: torch.Tensor | None, pred_score: torch.Tensor | None, gt_box: torch.Tensor) -> None:
        """One frame: predicted corners [P, 8, 3] and scores [P] (or None), GT corners [G, 8, 3]."""
        for iou in self.iou_thresholds:
            entry = self.result_stat[iou]
            before = (len(entry["tp"]), len(entry["fp"]), len(entry["score"]), entry["gt"])
            add_detections(pred_box, pred_score, gt_box, self.result_stat, iou)
            self.frames[iou].append((entry["tp"][before[0]:], entry["fp"][before[1]:], entry["score"][before[2]:],
                                     int(entry["gt"] - before[3])))
        self.num_frames += 1

    def average_precision(self, iou: float, global_sort: bool = True) -> float:
        """AP at ``iou``; NaN when there is no ground truth. Does not modify the stats."""
        if self.result_stat[iou]["gt"] == 0:
            return math.nan
        return average_precision(self.result_stat, iou, global_sort)[0]

    def summary(self, resamples: int = BOOTSTRAP_RESAMPLES) -> dict[str, float | list[float]]:
        """``ap30``, ``ap50``, ``ap70`` (global sort), ``*_per_frame`` (OpenCOOD's default
        order) and ``*_ci95`` ([low, high], bootstrap over frames; left out when
        ``resamples`` is 0)."""
        out: dict[str, float | list[float]] = {}
        for iou in self.iou_thresholds:
            key = f"ap{round(iou * 100)}"
            out[key] = self.average_precision(iou, global_sort=True)
            out[f"{key}_per_frame"] = self.average_precision(iou, global_sort=False)
            if resamples:
                out[f"{key}_ci95"] = list(bootstrap_ap_interval(self.frames[iou], resamples))
        return out


# ---------------------------------------------------------------------------------------
# Evaluation split by visibility: objects the ego sees vs. objects only collaborators see
# ---------------------------------------------------------------------------------------

EGO_VISIBLE = "ego_visible"
COLLAB_ONLY = "collab_only"
UNSEEN = "unseen"
SUBSETS = (EGO_VISIBLE, COLLAB_ONLY)
#: default: an object is ego-visible when the ego's own scan has at least this many points on it
MIN_EGO_HITS = 1
#: how the subsets are drawn, written to every summary. 3: a detection that matches no GT box
#: is a false positive only in the subset of the area it lies on (:func:`region_label`: the
#: ego's scan has points in its footprint, or not); before, every such detection of a frame
#: counted against both subsets, so the small collaboration-only subset (5 % of the boxes)
#: had its precision set by the false positives of the whole map. 2 keeps the ego's own
#: vehicle out of both subsets (in the OPV2V layout only the collaborators label it, and a
#: model finds it at the origin without any message); 1 (summaries without the key)
#: counted it as collaboration-only
VISIBILITY_SUBSETS_VERSION = 3


def visibility_label(hits_per_agent: dict[int, int] | None, ego_id: int, min_ego_hits: int = MIN_EGO_HITS) -> str:
    """Subset of one GT object from its LiDAR hit counts per agent id.

    ``ego_visible``: the ego's scan has >= ``min_ego_hits`` points on it.
    ``collab_only``: fewer than ``min_ego_hits`` ego points (0 with the default of 1), but
    >= 1 point in the scan of some other agent.
    ``unseen``: neither (or no hit counts known): "don't care" in both subsets.
    """
    if not hits_per_agent:
        return UNSEEN
    hits = {int(k): int(v) for k, v in hits_per_agent.items()}
    if hits.get(int(ego_id), 0) >= min_ego_hits:
        return EGO_VISIBLE
    if any(v >= 1 for k, v in hits.items() if k != int(ego_id)):
        return COLLAB_ONLY
    return UNSEEN


def region_label(ego_points_in_footprint: int, min_ego_hits: int = MIN_EGO_HITS) -> str:
    """Subset of the area a detection covers, from the ego's own points inside its BEV
    footprint (any height, ground included): ``ego_visible`` with >= ``min_ego_hits``
    points (the ego sees the place, so a false detection there is the ego-visible subset's),
    else ``collab_only`` (the ego's scan does not reach it)."""
    return EGO_VISIBLE if int(ego_points_in_footprint) >= min_ego_hits else COLLAB_ONLY


def match_with_dont_care(pred_box: torch.Tensor | None, pred_score: torch.Tensor | None, gt_box: torch.Tensor,
                         care: np.ndarray, iou_thresh: float,
                         counts_as_fp: np.ndarray | None = None) -> tuple[list[int], list[int], list[float]]:
    """Greedy matching as OpenCOOD's ``caluclate_tp_fp``, with "don't care" GT boxes.

    Detections in descending score order each take the remaining GT box (care or not)
    of highest BEV polygon IoU (OpenCOOD's ``convert_format`` / ``compute_iou``). At
    IoU >= ``iou_thresh`` the GT box is consumed; the detection is a TP when the box
    is cared for and is ignored (neither TP nor FP) when it is "don't care". Below the
    threshold it is a FP, or ignored where ``counts_as_fp`` (one flag per detection, in the
    order of ``pred_box``; default: all true) is false. Returns per kept detection ``tp``,
    ``fp`` and ``score``.
    """
    from opencood.utils import common_utils

    tp: list[int] = []
    fp: list[int] = []
    scores: list[float] = []
    if pred_box is None or pred_score is None or len(pred_box) == 0:
        return tp, fp, scores
    det = common_utils.torch_tensor_to_numpy(pred_box)
    det_score = common_utils.torch_tensor_to_numpy(pred_score).ravel()
    gt = common_utils.torch_tensor_to_numpy(gt_box)
    order = np.argsort(-det_score, kind="stable")
    det_polygons = list(common_utils.convert_format(det))
    gt_polygons = list(common_utils.convert_format(gt)) if len(gt) else []
    gt_care = [bool(c) for c in np.asarray(care, dtype=bool).ravel()]
    if len(gt_care) != len(gt_polygons):
        raise ValueError(f"{len(gt_care)} care flags for {len(gt_polygons)} GT boxes")
    fp_flags = np.ones(len(det), dtype=bool) if counts_as_fp is None else np.asarray(counts_as_fp, dtype=bool).ravel()
    if len(fp_flags) != len(det):
        raise ValueError(f"{len(fp_flags)} false-positive flags for {len(det)} detections")
    for i in order:
        ious = common_utils.compute_iou(det_polygons[i], gt_polygons) if gt_polygons else np.zeros(0)
        if len(gt_polygons) == 0 or np.max(ious) < iou_thresh:
            if not fp_flags[i]:
                continue
            tp.append(0)
            fp.append(1)
            scores.append(float(det_score[i]))
            continue
        j = int(np.argmax(ious))
        gt_polygons.pop(j)
        if gt_care.pop(j):
            tp.append(1)
            fp.append(0)
            scores.append(float(det_score[i]))
    return tp, fp, scores


class SplitDetectionStats:
    """AP per visibility subset (``ego_visible`` / ``collab_only``), other GT boxes "don't care".

    For subset S, the GT boxes labelled S count (recall denominator), every other GT box
    of the frame is "don't care" (:func:`match_with_dont_care`), and a detection that
    matches no GT box is a false positive of S only when its area is S's
    (:func:`region_label`, given per detection to :meth:`add_frame`); detections are sorted
    globally by score and AP is OpenCOOD's ``voc_ap``, as :class:`DetectionStats`.
    """

    def __init__(self, iou_thresholds: tuple[float, ...] = IOU_THRESHOLDS, subsets: tuple[str, ...] = SUBSETS) -> None:
        self.iou_thresholds = iou_thresholds
        self.subsets = subsets
        self.stat = {s: {iou: {"tp": [], "fp": [], "score": []} for iou in iou_thresholds} for s in subsets}
        self.frames: dict[str, dict[float, list[FrameMatches]]] = {s: {iou: [] for iou in iou_thresholds}
                                                                   for s in subsets}
        self.num_gt = {s: 0 for s in subsets}
        self.num_frames = 0

    def add_frame(self, pred_box: torch.Tensor | None, pred_score: torch.Tensor | None, gt_box: torch.Tensor,
                  labels: list[str], regions: list[str] | None = None) -> None:
        """One frame: predictions as :meth:`DetectionStats.add_frame`, one subset label per GT
        box and, in ``regions``, one area label per detection (:func:`region_label`; None:
        an unmatched detection is a false positive of every subset)."""
        if len(labels) != len(gt_box):
            raise ValueError(f"{len(labels)} labels for {len(gt_box)} GT boxes")
        num_detections = 0 if pred_box is None else len(pred_box)
        if regions is not None and len(regions) != num_detections:
            raise ValueError(f"{len(regions)} region labels for {num_detections} detections")
        labels_arr = np.asarray(labels, dtype=object)
        regions_arr = None if regions is None else np.asarray(regions, dtype=object)
        for subset in self.subsets:
            care = labels_arr == subset
            counts_as_fp = None if regions_arr is None else regions_arr == subset
            self.num_gt[subset] += int(care.sum())
            for iou in self.iou_thresholds:
                tp, fp, scores = match_with_dont_care(pred_box, pred_score, gt_box, care, iou, counts_as_fp)
                entry = self.stat[subset][iou]
                entry["tp"] += tp
                entry["fp"] += fp
                entry["score"] += scores
                self.frames[subset][iou].append((tp, fp, scores, int(care.sum())))
        self.num_frames += 1

    def average_precision(self, subset: str, iou: float) -> float:
        """AP of ``subset`` at ``iou`` (global score sort); NaN without GT in the subset."""
        entry = self.stat[subset][iou]
        if self.num_gt[subset] == 0:
            return math.nan
        return global_sort_ap(entry["tp"], entry["fp"], entry["score"], self.num_gt[subset])

    def summary(self, resamples: int = BOOTSTRAP_RESAMPLES) -> dict[str, float | int | list[float]]:
        """``ap30_ego_visible`` ... ``ap70_collab_only``, their ``*_ci95`` (bootstrap over
        frames; none when ``resamples`` is 0), ``recall30_ego_visible`` ... (the share of the
        subset's GT boxes that some kept detection matches; NaN without any) and
        ``num_gt_ego_visible`` / ``num_gt_collab_only``."""
        out: dict[str, float | int | list[float]] = {}
        for subset in self.subsets:
            for iou in self.iou_thresholds:
                key = f"ap{round(iou * 100)}_{subset}"
                out[key] = self.average_precision(subset, iou)
                if resamples:
                    out[f"{key}_ci95"] = list(bootstrap_ap_interval(self.frames[subset][iou], resamples))
                matched = sum(self.stat[subset][iou]["tp"])
                out[f"recall{round(iou * 100)}_{subset}"] = matched / self.num_gt[subset] if self.num_gt[subset] \
                    else math.nan
        for subset in self.subsets:
            out[f"num_gt_{subset}"] = self.num_gt[subset]
        return out
