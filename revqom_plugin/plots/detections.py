"""BEV detection pictures: every agent's LiDAR points, ground-truth and predicted boxes, in metres."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Sequence

import numpy as np

from .style import headless_pyplot, save_figure

#: point colours of the agents, the ego's first
AGENT_COLOURS = ("0.25", "#1f78b4", "#ff7f00", "#6a3d9a", "#b15928")
GT_COLOUR = "limegreen"
PREDICTION_COLOUR = "red"


def _bev_outline(corners: np.ndarray) -> np.ndarray:
    """The BEV rectangle of OpenCOOD corners [8, 3] (bottom face, closed), [5, 2]."""
    return corners[[0, 1, 2, 3, 0], :2]


def _boxes(corners: Any) -> np.ndarray:
    return np.zeros((0, 8, 3)) if corners is None else np.asarray(corners, dtype=np.float64).reshape(-1, 8, 3)


def _count_in_view(boxes: np.ndarray, view: tuple[float, float, float, float] | None) -> int:
    if view is None or not len(boxes):
        return len(boxes)
    centre = boxes[:, :, :2].mean(axis=1)
    return int(((centre[:, 0] >= view[0]) & (centre[:, 0] <= view[2])
                & (centre[:, 1] >= view[1]) & (centre[:, 1] <= view[3])).sum())


def draw_bev_detections(points_by_agent: Sequence[tuple[str, np.ndarray]], gt_corners: Any, pred_corners: Any,
                        title: str = "", lidar_range: tuple[float, float, float, float] | None = None) -> Any:
    """BEV picture in the ego frame: each agent's points [P, >=3] in its own colour (ego
    first, ``(label, points)`` pairs), ground-truth boxes green, predictions red (OpenCOOD
    corners [N, 8, 3]); ``lidar_range`` (x_min, y_min, x_max, y_max) in metres sets the
    view (default: the data's extent). Returns the figure."""
    plt = headless_pyplot()
    from matplotlib.lines import Line2D

    gt, pred = _boxes(gt_corners), _boxes(pred_corners)
    fig, ax = plt.subplots(figsize=(8.4, 8))
    handles = []
    for i, (label, points) in enumerate(points_by_agent):
        pts = np.asarray(points, dtype=np.float64).reshape(len(points), -1) if len(points) else np.zeros((0, 3))
        if lidar_range is not None and len(pts):
            pts = pts[(pts[:, 0] >= lidar_range[0]) & (pts[:, 0] <= lidar_range[2])
                      & (pts[:, 1] >= lidar_range[1]) & (pts[:, 1] <= lidar_range[3])]
        colour = AGENT_COLOURS[i % len(AGENT_COLOURS)]
        ax.scatter(pts[:, 0], pts[:, 1], s=0.25, color=colour, linewidths=0, rasterized=True)
        handles.append(Line2D([], [], color=colour, marker=".", linestyle="", markersize=8,
                              label=f"{label}: {len(pts)} points"))
    for boxes, colour, width in ((gt, GT_COLOUR, 1.6), (pred, PREDICTION_COLOUR, 1.0)):
        for box in boxes:
            outline = _bev_outline(box)
            ax.plot(outline[:, 0], outline[:, 1], color=colour, linewidth=width)
    ax.plot([0], [0], marker="^", color="blue", markersize=8, linestyle="")
    if lidar_range is not None:
        ax.set_xlim(lidar_range[0], lidar_range[2])
        ax.set_ylim(lidar_range[1], lidar_range[3])
    ax.set_aspect("equal")
    ax.set_xlabel("x (m, ego LiDAR frame)")
    ax.set_ylabel("y (m)")
    handles += [Line2D([], [], color=GT_COLOUR, label=f"ground truth ({_count_in_view(gt, lidar_range)} in view)"),
                Line2D([], [], color=PREDICTION_COLOUR,
                       label=f"prediction ({_count_in_view(pred, lidar_range)} in view)"),
                Line2D([], [], color="blue", marker="^", linestyle="", label="ego")]
    ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=9, frameon=False)
    ax.set_title(title or "BEV detections")
    return fig


def bev_detection_figure(points_by_agent: Sequence[tuple[str, np.ndarray]], gt_corners: Any, pred_corners: Any,
                         path: Path, title: str = "",
                         lidar_range: tuple[float, float, float, float] | None = None) -> Path:
    """:func:`draw_bev_detections` written to ``path`` (PNG)."""
    return save_figure(draw_bev_detections(points_by_agent, gt_corners, pred_corners, title, lidar_range), path)
