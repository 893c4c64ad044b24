"""Visibility statistics of a generated split: how many ground-truth vehicles the ego
sees (>= ``min_points`` points) alone and with all agents fused.

Ground truth is assembled as OpenCOOD does: the union of the ``vehicles`` of every agent
within ``com_range`` of the ego, projected into the ego's LiDAR frame, kept when all 8
box corners lie inside ``lidar_range``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Sequence

import numpy as np

from ..formats.yaml_files import load_yaml_file
from .geometry import pose_to_matrix

#: OpenCOOD's PointPillar range for OPV2V
OPV2V_RANGE = (-140.8, -40.0, -3.0, 140.8, 40.0, 1.0)
COM_RANGE = 70.0


def _corners(extent: Sequence[float]) -> np.ndarray:
    e = np.asarray(extent, float)
    signs = np.array([[sx, sy, sz] for sx in (1, -1) for sy in (1, -1) for sz in (1, -1)], float)
    return signs * e


def _in_range(v: dict[str, Any], to_ego: np.ndarray, lidar_range: Sequence[float]) -> bool:
    pose = [*np.add(v["location"], v["center"]), *v["angle"]]
    m = to_ego @ pose_to_matrix(pose)
    c = _corners(v["extent"]) @ m[:3, :3].T + m[:3, 3]
    lo, hi = np.asarray(lidar_range[:3]), np.asarray(lidar_range[3:])
    return bool(np.all((c >= lo) & (c <= hi)))


def frame_visibility(agent_yamls: dict[str, dict[str, Any]], lidar_range: Sequence[float] = OPV2V_RANGE,
                     com_range: float = COM_RANGE, ego: str | None = None) -> list[dict[str, Any]]:
    """Per ground-truth vehicle of one timestep: id, type, ego points, fused points.

    ``agent_yamls`` maps agent folder names to their loaded yaml; the ego is ``ego``, by
    default the first string-sorted folder (OpenCOOD's choice). The ego's own vehicle
    (labelled only by the collaborators' yamls) is left out, as in the evaluation's
    visibility subsets: it is at the origin and never needs a message.
    """
    names = sorted(agent_yamls)
    if ego is not None:
        names.remove(ego)
        names.insert(0, ego)
    ego_params = agent_yamls[names[0]]
    ego_pose = ego_params["lidar_pose"]
    to_ego = np.linalg.inv(pose_to_matrix(ego_pose))
    in_com = [n for n in names if np.hypot(agent_yamls[n]["lidar_pose"][0] - ego_pose[0],
                                           agent_yamls[n]["lidar_pose"][1] - ego_pose[1]) <= com_range]
    gt: dict[int, dict[str, Any]] = {}
    for n in in_com:
        gt.update(agent_yamls[n]["vehicles"])
    out = []
    ego_id = int(names[0])
    for vid, v in gt.items():
        if int(vid) == ego_id or not _in_range(v, to_ego, lidar_range):
            continue
        per = v["num_lidar_hits_per_agent"]
        out.append({"id": int(vid), "type": v.get("type"),
                    "ego": int(per.get(ego_id, 0)),
                    "fused": int(sum(per.get(int(n), 0) for n in in_com))})
    return out


def split_visibility(split_dir: Path | str, lidar_range: Sequence[float] = OPV2V_RANGE, min_points: int = 5,
                     max_frames: int | None = None) -> dict[str, Any]:
    """Shares of ground-truth vehicles with fewer than ``min_points`` ego / fused points."""
    split_dir = Path(split_dir)
    rows: list[dict[str, Any]] = []
    counts: list[int] = []
    frames = 0
    for scenario in sorted(p for p in split_dir.iterdir() if p.is_dir()):
        agents = sorted(p.name for p in scenario.iterdir() if p.is_dir())
        stamps = sorted(p.stem for p in (scenario / agents[0]).glob("*.yaml"))
        for stamp in stamps:
            if max_frames is not None and frames >= max_frames:
                break
            yamls = {a: load_yaml_file(scenario / a / f"{stamp}.yaml") for a in agents}
            vis = frame_visibility(yamls, lidar_range)
            rows += vis
            counts.append(len(vis))
            frames += 1
    ego = np.array([r["ego"] for r in rows])
    fused = np.array([r["fused"] for r in rows])
    n = max(1, len(rows))
    return {
        "frames": frames,
        "gt_vehicles": len(rows),
        "gt_per_frame_mean": round(float(np.mean(counts)) if counts else 0.0, 2),
        "gt_per_frame_max": int(max(counts)) if counts else 0,
        "share_ego_below": round(float(np.sum(ego < min_points)) / n, 4),
        "share_fused_below": round(float(np.sum(fused < min_points)) / n, 4),
        "share_recovered_by_fusion": round(float(np.sum((ego < min_points) & (fused >= min_points))) / n, 4),
        "min_points": min_points,
        "lidar_range": list(lidar_range),
    }
