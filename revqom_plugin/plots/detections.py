"""BEV detection pictures: LiDAR points, ground-truth and predicted boxes, in metres."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from .style import headless_pyplot, save_figure


def _bev_outline(corners: np.ndarray) -> np.ndarray:
    """The BEV rectangle of OpenCOOD corners [8, 3] (bottom face, closed), [5, 2]."""
    return corners[[0, 1, 2, 3, 0], :2]


def bev_detection_figure(points: np.ndarray, gt_corners: np.ndarray,
                         pred_corners: np.ndarray | None, path: Path, title: str = "",
                         lidar_range: tuple[float, float, float, float] | None = None) -> Path:
    """BEV scatter of LiDAR points [P, >=3] (ego frame), GT boxes green, predictions red.

    ``lidar_range`` (x_min, y_min, x_max, y_max) sets the axes (default: the points' extent).
    """
    plt = headless_pyplot()
    from matplotlib.lines import Line2D

    def arr(x: Any) -> np.ndarray:
        if x is None:
            return np.zeros((0, 8, 3))
        return np.asarray(x, dtype=np.float64)

    pts, gt, pred = arr(points), arr(gt_corners), arr(pred_corners)
    fig, ax = plt.subplots(figsize=(8, 8))
    if len(pts):
        ax.scatter(pts[:, 0], pts[:, 1], s=0.3, c="0.35", linewidths=0, rasterized=True)
    for box in gt:
        outline = _bev_outline(box)
        ax.plot(outline[:, 0], outline[:, 1], color="limegreen", linewidth=1.4)
    for box in pred:
        outline = _bev_outline(box)
        ax.plot(outline[:, 0], outline[:, 1], color="red", linewidth=1.0)
    ax.plot([0], [0], marker="^", color="blue", markersize=8)
    if lidar_range is not None:
        ax.set_xlim(lidar_range[0], lidar_range[2])
        ax.set_ylim(lidar_range[1], lidar_range[3])
    ax.set_aspect("equal")
    ax.set_xlabel("x (m, ego frame)")
    ax.set_ylabel("y (m)")
    def shown(boxes: np.ndarray) -> int:
        if lidar_range is None or not len(boxes):
            return len(boxes)
        centre = boxes[:, :, :2].mean(axis=1)
        return int(((centre[:, 0] >= lidar_range[0]) & (centre[:, 0] <= lidar_range[2])
                    & (centre[:, 1] >= lidar_range[1]) & (centre[:, 1] <= lidar_range[3])).sum())

    ax.legend(handles=[Line2D([], [], color="limegreen", label=f"ground truth ({shown(gt)} in view, {len(gt)} all)"),
                       Line2D([], [], color="red", label=f"prediction ({shown(pred)} in view, {len(pred)} all)"),
                       Line2D([], [], color="blue", marker="^", linestyle="", label="ego")],
              loc="upper right", fontsize=9)
    ax.set_title(title or "BEV detections")
    return save_figure(fig, path)
