"""Intervals over test frames: the bootstrap of AP and the paired bootstrap of a difference."""

from __future__ import annotations

import math

import numpy as np
import pytest

pytest.importorskip("opencood")

from revqom_plugin.opencood.metrics import (  # noqa: E402
    DetectionStats,
    bootstrap_ap_interval,
    paired_bootstrap_difference,
    resampled_aps,
)
from revqom_plugin.opencood.shims import apply_compat_shims  # noqa: E402
from revqom_plugin.opencood.stack.evaluation import global_sort_ap  # noqa: E402


def frames(hit_rate: float, count: int = 60, seed: int = 0) -> list:
    """``count`` frames of 4 GT boxes and 4 detections each; a detection is a TP with
    probability ``hit_rate``, with a higher score when it is."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(count):
        tp = (rng.random(4) < hit_rate).astype(int).tolist()
        scores = [0.5 + 0.4 * t + 0.1 * rng.random() for t in tp]
        out.append((tp, [1 - t for t in tp], scores, 4))
    return out


def test_the_interval_holds_the_estimate_and_shrinks_with_more_frames() -> None:
    apply_compat_shims()
    few, many = frames(0.6, 30), frames(0.6, 300)
    for sample in (few, many):
        pooled = global_sort_ap(sum((f[0] for f in sample), []), sum((f[1] for f in sample), []),
                                sum((f[2] for f in sample), []), sum(f[3] for f in sample))
        low, high = bootstrap_ap_interval(sample, resamples=300)
        assert low <= pooled <= high and 0.0 <= low < high <= 1.0
    assert np.subtract(*bootstrap_ap_interval(many, 300)[::-1]) < np.subtract(*bootstrap_ap_interval(few, 300)[::-1])
    assert bootstrap_ap_interval(few, 200, seed=3) == bootstrap_ap_interval(few, 200, seed=3)
    perfect = [([1, 1], [0, 0], [0.9, 0.8], 2)] * 10
    assert bootstrap_ap_interval(perfect, 100) == (pytest.approx(1.0), pytest.approx(1.0))
    assert all(math.isnan(v) for v in bootstrap_ap_interval([], 10))


def test_resampled_aps_equal_opencoods_ap_of_each_pooled_resample() -> None:
    """The weighted AP of a resample is OpenCOOD's voc_ap of its frames' detections pooled
    (a frame drawn k times k times), also with empty frames, frames without ground truth
    and resamples that draw no ground truth at all."""
    apply_compat_shims()
    rng = np.random.default_rng(5)
    sample = []
    for _ in range(40):
        n = int(rng.integers(0, 12))
        tp = (rng.random(n) < 0.4).astype(int).tolist()
        sample.append((tp, [1 - t for t in tp], rng.random(n).tolist(), int(rng.integers(0, 4))))
    counts = np.stack([np.bincount(rng.integers(0, 40, 40), minlength=40) for _ in range(70)])
    counts[0] = 0
    counts[0, [i for i, f in enumerate(sample) if f[3] == 0][0]] = 3  # draws no ground-truth box
    fast = resampled_aps(sample, counts)
    for row, value in zip(counts, fast):
        pooled = [f for f, k in zip(sample, row) for _ in range(k)]
        total = sum(f[3] for f in pooled)
        expected = global_sort_ap(sum((f[0] for f in pooled), []), sum((f[1] for f in pooled), []),
                                  sum((f[2] for f in pooled), []), total) if total else math.nan
        assert value == pytest.approx(expected, abs=1e-12, nan_ok=True)
    assert math.isnan(fast[0]) and not np.isnan(fast[1:]).any()


def test_paired_difference() -> None:
    apply_compat_shims()
    a = frames(0.6, 100, seed=1)
    difference, low, high = paired_bootstrap_difference(a, a, resamples=200)
    assert difference == low == high == 0.0
    better = [([1] * 4, [0] * 4, [0.9] * 4, 4) for _ in a]  # finds every box on every frame
    difference, low, high = paired_bootstrap_difference(better, a, resamples=200)
    assert 0.0 < low <= difference <= high
    with pytest.raises(ValueError, match="same frames"):
        paired_bootstrap_difference(a, a[:-1])


def test_detection_stats_keep_each_frames_matches() -> None:
    apply_compat_shims()
    import torch
    from opencood.utils.box_utils import boxes_to_corners_3d

    gt = boxes_to_corners_3d(torch.tensor([[0.0, 0, 0, 1.5, 1.8, 4.0, 0], [10.0, 0, 0, 1.5, 1.8, 4.0, 0]]), "hwl")
    stats = DetectionStats()
    stats.add_frame(gt[:1], torch.tensor([0.9]), gt)  # one of two found
    stats.add_frame(None, None, gt[:1])  # nothing detected
    assert [f[3] for f in stats.frames[0.5]] == [2, 1]
    assert stats.frames[0.5][0][:3] == ([1], [0], [pytest.approx(0.9)]) and stats.frames[0.5][1][:3] == ([], [], [])
    summary = stats.summary(resamples=50)
    assert summary["ap50"] == pytest.approx(1 / 3, abs=0.02) and len(summary["ap50_ci95"]) == 2
    assert "ap50_ci95" not in stats.summary(resamples=0)
