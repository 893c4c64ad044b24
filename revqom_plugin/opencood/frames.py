"""What a test frame holds: its agents and their points, which GT box is which vehicle, who saw it.

OpenCOOD's ``post_process`` returns GT corners without ids. Its ``generate_gt_bbx`` walks
the batch's agents (``{'ego': ...}`` for early / intermediate fusion, every CAV for late
fusion), stacks each one's ``object_bbx_center[object_bbx_mask == 1]`` with the batch's
``object_ids`` (same order), keeps the first occurrence of each id in the order
``[ids.index(x) for x in set(ids)]`` and then drops boxes outside ``GT_RANGE``.
:func:`gt_boxes_with_ids` repeats exactly these steps carrying the ids along, so the ids
line up with the returned GT boxes (``frame_visibility_labels`` checks the corners agree).

The hit counts come from the yamls of the frame (``dataset.scenario_database``: per
scenario, per agent folder, per timestamp ``{'yaml': path, ...}`` and ``'ego'``): each
vehicle entry of the synthetic data carries ``num_lidar_hits_per_agent`` {agent id:
points}. A vehicle's entry is looked up in the ego's yaml first and, for vehicles the
ego's file does not list, in the other agents' yamls of the same timestamp (the counts are
the same in every file). The ego vehicle itself, labelled only by the collaborators, gets no
counts, so it is in neither subset: with none of the ego's points on it, it would otherwise
count as collaboration-only in every frame although a model finds it at the origin without
any message (``VISIBILITY_SUBSETS_VERSION`` 2).
A detection's area is labelled the same way from the ego's own scan
(:func:`frame_detection_regions`): a detection that matches no GT box is a false positive
of the ego-visible subset where the ego's points fall in its footprint, else of the
collaboration-only subset (``VISIBILITY_SUBSETS_VERSION`` 3).
On the DAIR-V2X-C layout (our :class:`IntermediateFusionDatasetDAIR`, which has no
scenario database) they come from the frame's cooperative label file: each object there
carries ``num_lidar_hits_per_agent`` {"0": vehicle (the ego), "1": infrastructure}, and
an object's id is its position in that list.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch

from ..formats.yaml_files import load_yaml_file
from .metrics import MIN_EGO_HITS, region_label, visibility_label


def gt_boxes_with_ids(data_dict: dict, order: str) -> tuple[torch.Tensor, list[int]]:
    """GT corners [G, 8, 3] and their object ids, in the order of OpenCOOD's ``generate_gt_bbx``."""
    from opencood.utils import box_utils

    corner_list, id_list = [], []
    for cav_content in data_dict.values():
        centre = cav_content["object_bbx_center"]
        mask = cav_content["object_bbx_mask"]
        ids = list(cav_content["object_ids"])
        centre = centre[mask == 1]
        if len(ids) != len(centre):
            raise ValueError(f"{len(ids)} object_ids for {len(centre)} GT boxes (batch size must be 1)")
        corner = box_utils.boxes_to_corners_3d(centre, order)
        corner_list.append(box_utils.project_box3d(corner.float(), cav_content["transformation_matrix"]))
        id_list += ids
    corners = torch.vstack(corner_list)
    selected = [id_list.index(x) for x in set(id_list)]
    corners, ids = corners[selected], [id_list[i] for i in selected]
    keep = box_utils.get_mask_for_boxes_within_range_torch(corners)
    return corners[keep], [i for i, k in zip(ids, keep.tolist()) if k]


def _frame_timestamp(dataset: Any, idx: int) -> tuple[dict, str] | None:
    """The scenario (``scenario_database`` entry) and timestamp key of frame ``idx``; None
    without a scenario database."""
    database = getattr(dataset, "scenario_database", None)
    len_record = getattr(dataset, "len_record", None)
    if not database or len_record is None:
        return None
    scenario_index = next((i for i, end in enumerate(len_record) if idx < end), None)
    if scenario_index is None:
        raise IndexError(f"frame {idx} beyond the dataset ({len_record[-1]} frames)")
    scenario = database[scenario_index]
    timestamp_index = idx if scenario_index == 0 else idx - len_record[scenario_index - 1]
    return scenario, dataset.return_timestamp_key(scenario, timestamp_index)


def frame_yamls(dataset: Any, idx: int) -> tuple[str, dict[str, str]] | None:
    """Ego agent folder and {agent folder: yaml path} of frame ``idx``; None without a scenario database."""
    found = _frame_timestamp(dataset, idx)
    if found is None:
        return None
    scenario, timestamp = found
    ego = next(cav for cav, content in scenario.items() if content.get("ego"))
    paths = {cav: content[timestamp]["yaml"] for cav, content in scenario.items() if timestamp in content}
    return ego, paths


def frame_ego_points(dataset: Any, idx: int) -> np.ndarray:
    """The ego's own LiDAR points [P, 4] of frame ``idx`` (x, y, z in metres in its sensor
    frame, the frame of the detections; intensity): read from the ego's ``.pcd`` alone in the
    OPV2V layout, from ``retrieve_base_data`` otherwise (DAIR-V2X-C)."""
    found = _frame_timestamp(dataset, idx)
    if found is None:
        base = dataset.retrieve_base_data(idx)
        return np.asarray(next(c for c in base.values() if c["ego"])["lidar_np"])
    from opencood.utils import pcd_utils

    scenario, timestamp = found
    ego = next(content for content in scenario.values() if content.get("ego"))
    return np.asarray(pcd_utils.pcd_to_np(ego[timestamp]["lidar"]))


def points_in_footprints(points_xy: np.ndarray, corners: np.ndarray) -> np.ndarray:
    """How many of ``points_xy`` [P, 2] lie in each box's BEV footprint (``corners`` [D, 8, 3]
    as OpenCOOD's ``boxes_to_corners_3d``, bottom face first): [D] counts, any height.

    Each box tests only the points of its axis-aligned bounding box (points sorted by x once),
    not all P: a scan has ~50 000 points and a frame up to a few hundred detections."""
    corners = np.asarray(corners, dtype=np.float64)
    counts = np.zeros(len(corners), dtype=np.int64)
    if len(corners) == 0:
        return counts
    points = np.asarray(points_xy, dtype=np.float64)[:, :2]
    points = points[np.argsort(points[:, 0], kind="stable")]
    footprints = corners[:, :4, :2]
    low, high = footprints.min(axis=1), footprints.max(axis=1)  # [D, 2] bounding boxes
    starts = np.searchsorted(points[:, 0], low[:, 0], side="left")
    stops = np.searchsorted(points[:, 0], high[:, 0], side="right")
    for d, (start, stop) in enumerate(zip(starts, stops)):
        near = points[start:stop]
        near = near[(near[:, 1] >= low[d, 1]) & (near[:, 1] <= high[d, 1])]
        origin = footprints[d, 0]  # corners 1 and 3 are corner 0's neighbours on the bottom face
        edge_u, edge_v = footprints[d, 1] - origin, footprints[d, 3] - origin
        s = (near - origin) @ edge_u / (edge_u @ edge_u)
        t = (near - origin) @ edge_v / (edge_v @ edge_v)
        counts[d] = np.count_nonzero((s >= 0) & (s <= 1) & (t >= 0) & (t <= 1))
    return counts


def frame_detection_regions(dataset: Any, idx: int, pred_box: torch.Tensor | None,
                            min_ego_hits: int = MIN_EGO_HITS) -> list[str]:
    """Area label (:func:`~.metrics.region_label`) per detection of frame ``idx`` (``pred_box``
    [D, 8, 3] corners in the ego's frame): whether the ego's own scan has points in its footprint."""
    if pred_box is None or len(pred_box) == 0:
        return []
    counts = points_in_footprints(frame_ego_points(dataset, idx)[:, :2], pred_box.detach().cpu().numpy())
    return [region_label(int(c), min_ego_hits) for c in counts]


def dair_hit_counts(dataset: Any, idx: int, object_ids: list[int]) -> tuple[int, dict[int, dict[int, int]]] | None:
    """:func:`frame_hit_counts` on the DAIR-V2X-C layout (a dataset with
    ``cooperative_labels``); None for a dataset of another layout or labels without counts."""
    if not hasattr(dataset, "cooperative_labels"):
        return None
    from ..formats.dair import VEHICLE_ID

    _, objects = dataset.cooperative_labels(idx)
    if not any(isinstance(o, dict) and "num_lidar_hits_per_agent" in o for o in objects):
        return None  # real DAIR-V2X labels: no hit counts
    hits = {int(i): {int(a): int(n) for a, n in objects[int(i)]["num_lidar_hits_per_agent"].items()}
            for i in object_ids if "num_lidar_hits_per_agent" in objects[int(i)]}
    return VEHICLE_ID, hits


def frame_hit_counts(dataset: Any, idx: int, object_ids: list[int]) -> tuple[int, dict[int, dict[int, int]]] | None:
    """Ego agent id and {object id: {agent id: hits}} for ``object_ids`` (in the OPV2V layout
    without the ego's own vehicle, which is thus "unseen"); None when the labels have no counts
    (OPV2V-layout yamls, or DAIR-layout cooperative labels)."""
    found = frame_yamls(dataset, idx)
    if found is None:
        return dair_hit_counts(dataset, idx, object_ids)
    ego, paths = found
    wanted = {int(i) for i in object_ids} - {int(ego)}
    hits: dict[int, dict[int, int]] = {}
    for cav in [ego, *[c for c in paths if c != ego]]:
        if wanted <= set(hits):
            break
        vehicles = load_yaml_file(paths[cav]).get("vehicles") or {}
        for vid, entry in vehicles.items():
            if int(vid) in wanted and int(vid) not in hits and "num_lidar_hits_per_agent" in entry:
                hits[int(vid)] = {int(a): int(n) for a, n in entry["num_lidar_hits_per_agent"].items()}
        if cav == ego and vehicles and not any("num_lidar_hits_per_agent" in v for v in vehicles.values()):
            return None  # the ego's labels carry no hit counts: not the synthetic data
    return int(ego), hits


def frame_visibility_labels(dataset: Any, idx: int, batch: dict, gt_box: torch.Tensor,
                            min_ego_hits: int = MIN_EGO_HITS) -> list[str] | None:
    """Subset label (``ego_visible`` / ``collab_only`` / ``unseen``) per GT box of ``post_process``.

    None when the frame's yamls carry no ``num_lidar_hits_per_agent``.
    """
    corners, ids = gt_boxes_with_ids(batch, dataset.post_processor.params["order"])
    if corners.shape != gt_box.shape or not torch.allclose(corners.to(gt_box.device, gt_box.dtype), gt_box,
                                                           atol=1e-4):
        raise RuntimeError("could not reproduce OpenCOOD's GT box order to map boxes to vehicle ids")
    counts = frame_hit_counts(dataset, idx, ids)
    if counts is None:
        return None
    ego_id, hits = counts
    return [visibility_label(hits.get(int(i)), ego_id, min_ego_hits) for i in ids]


def frame_agents(dataset: Any, idx: int) -> list[dict[str, Any]]:
    """The agents of frame ``idx`` in the order of the batch's feature rows (row 0 = ego).

    OpenCOOD's datasets stack the agents of ``scenario_database`` (sorted folder names,
    ego first) that lie within ``COM_RANGE`` of the ego. Each item: ``folder``, ``rsu``
    (the yaml's ``RSU``), ``row``.
    """
    from opencood.data_utils import datasets

    found = frame_yamls(dataset, idx)
    if found is None:
        raise ValueError("the dataset has no scenario_database: cannot tell the agents of a frame")
    ego, paths = found
    params = {cav: load_yaml_file(path) for cav, path in paths.items()}
    ego_pose = params[ego]["lidar_pose"]
    agents = []
    for cav, p in params.items():  # scenario order: ego first
        if math.hypot(p["lidar_pose"][0] - ego_pose[0], p["lidar_pose"][1] - ego_pose[1]) > datasets.COM_RANGE:
            continue
        agents.append({"folder": cav, "rsu": bool(p.get("RSU", False)), "row": len(agents)})
    return agents


def frame_points_by_agent(dataset: Any, idx: int) -> dict[str, np.ndarray]:
    """Agent folder -> its LiDAR points [P, 4] (x, y, z in metres, intensity) projected to
    the ego's LiDAR frame, for every agent of frame ``idx`` the dataset loads."""
    from opencood.utils.transformation_utils import x1_to_x2

    base = dataset.retrieve_base_data(idx)
    ego_pose = next(c for c in base.values() if c["ego"])["params"]["lidar_pose"]
    points_by_agent = {}
    for cav, content in base.items():
        points = np.asarray(content["lidar_np"], dtype=np.float64)
        matrix = x1_to_x2(content["params"]["lidar_pose"], ego_pose)
        xyz = np.c_[points[:, :3], np.ones(len(points))] @ matrix.T
        points_by_agent[str(cav)] = np.c_[xyz[:, :3], points[:, 3:]]
    return points_by_agent


def frame_with_rsu(dataset: Any) -> tuple[int, list[dict[str, Any]]]:
    """The first frame whose collaborators include an RSU (else the first frame with a
    collaborator, else frame 0), with its agents (:func:`frame_agents`)."""
    fallback = None
    for idx in range(len(dataset)):
        agents = frame_agents(dataset, idx)
        if any(a["rsu"] for a in agents[1:]) and not agents[0]["rsu"]:
            return idx, agents
        if fallback is None and len(agents) > 1:
            fallback = (idx, agents)
    return fallback if fallback is not None else (0, frame_agents(dataset, 0))
