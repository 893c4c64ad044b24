"""The DAIR-V2X-C cooperative layout (``revqom-make-data --layout dair``).

The scenes are the simulator's (town, traffic, ray-cast LiDAR of
:mod:`revqom_plugin.sim.writer`); of its agents only the ego CAV (the DAIR *vehicle
side*) and the roadside unit (the *infrastructure side*) are scanned and written, since
DAIR-V2X-C has exactly one vehicle and one infrastructure. The other CAVs of a scenario
stay in the scene as ordinary traffic (scanned, labelled). Files, as
``revqom_plugin.opencood.datasets.IntermediateFusionDatasetDAIR`` reads them
(``<v>`` / ``<i>`` = 6-digit vehicle / infrastructure frame ids, which differ)::

    root/cooperative/data_info.json                        one entry per frame pair
    root/cooperative/label_world/<v>.json                  world-frame boxes
    root/vehicle-side/velodyne/<v>.pcd                     x y z intensity (float32), binary
    root/vehicle-side/calib/lidar_to_novatel/<v>.json      {"transform": {rotation, translation}}
    root/vehicle-side/calib/novatel_to_world/<v>.json      {rotation, translation}
    root/infrastructure-side/velodyne/<i>.pcd              x y z intensity, ascii
    root/infrastructure-side/calib/virtuallidar_to_world/<i>.json
    root/<split>.json                                      vehicle frame ids: train.json, val.json
                                                           (the ``validate`` split), test.json
    root/{vehicle,infrastructure}-side/velodyne/<id>_object_ids.npy   (ours, int16)

Frame ids: the frames of all splits (in config order, scenarios in order, timestamps in
order) are numbered k = 0, 1, ...; the vehicle id is ``dair.vehicle_frame_start + k`` and
the infrastructure id ``dair.infra_frame_start + k`` (defaults 0 and 500000).

Geometry (world = the simulator's world frame, z up; every matrix 4 x 4, written as a
3 x 3 ``rotation`` list and a 3 x 1 ``translation`` list ``[[x], [y], [z]]``):

* vehicle LiDAR -> world = ``pose_to_matrix(lidar_pose)`` of the ego's sensor (OpenCOOD's
  ``x_to_world``; the LiDAR tilts with the car). ``lidar_to_novatel`` is the fixed mount
  in a NovAtel-style INS frame (x right, y forward, z up, origin at the centre of the
  ego's box): a 90 degree yaw and ``[0, 0, h/2 + mount_above_roof]``;
  ``novatel_to_world = lidar_to_world @ inv(lidar_to_novatel)``, so the reader's
  ``novatel_to_world @ lidar_to_novatel`` gives the LiDAR pose back.
* infrastructure LiDAR -> world = the RSU sensor pose (level, on its pole). The written
  ``virtuallidar_to_world`` translation is the true one *minus* the scenario's
  ``system_error_offset`` (``delta_x``, ``delta_y``, metres): the reader adds the offset
  back, as for DAIR's calibration correction. Each scenario, with probability
  ``dair.offset_share``, draws both deltas uniformly in ``[-dair.offset_max,
  dair.offset_max]`` (rounded to mm), else has 0.0 / 0.0 (always a mapping, never ``""``).
* points are in each LiDAR's own frame; intensity = the simulator's [0, 1] intensity x
  255, rounded (DAIR's 0..255; the reader scales by 1/256).

Labels (``cooperative/label_world/<v>.json``, a list sorted by simulator vehicle id):
the vehicles within ``label_radius`` (120 m) of the vehicle LiDAR with at least one
point in the vehicle's or the infrastructure's scan of this frame, the ego itself
excluded. Each: ``type`` (``Car`` for hatchback / sedan / SUV, ``Van``, ``Truck``),
``world_8_points`` (the exact corners of the box, tilted with the ground, in DAIR's
order: bottom (+l,+w), (+l,-w), (-l,-w), (-l,+w), then the top face alike),
``3d_dimensions`` {h, w, l}, ``3d_location`` {x, y, z} (box centre, world),
``rotation`` (world yaw, radians), ``system_error_offset`` (the frame's), and, ours:
``num_lidar_hits_per_agent`` {"0": vehicle-scan points, "1": infrastructure-scan
points} (keys = the reader's agent ids; DAIR has no such field), ``sim_id`` (the
simulator's vehicle id, as in ``_object_ids.npy``) and ``sim_type``.

``data_info.json`` entries: ``infrastructure_image_path``, ``infrastructure_pointcloud_path``,
``vehicle_image_path``, ``vehicle_pointcloud_path``, ``cooperative_label_path`` (relative
paths; the images are not written, the paths only name the frame ids for loaders that
take them from there) and ``system_error_offset``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from ..formats.dair import (
    CORNER_SIGNS,
    DATA_INFO,
    INFRA_ID,
    INFRA_LIDAR_TO_WORLD,
    LABEL_WORLD,
    VEHICLE_ID,
    VEHICLE_LIDAR_TO_NOVATEL,
    VEHICLE_NOVATEL_TO_WORLD,
    calib_json,
    frame_entry,
    label_limits,
    layout_folders,
    rigid_inverse,
    split_file,
    write_json,
    write_pcd,
    written_infra_calib,
)
from .geometry import pose_to_matrix
from .presets import SimConfig, SplitConfig
from .stats import frame_visibility
from .writer import (
    Scenario,
    add_to_tally,
    build_scenario,
    moving_meshes,
    new_tally,
    scenario_seed,
    sensor_rng,
    simulate_frame,
    static_world,
    write_thinned,
)

#: the label range of the shipped DAIR hypes (hypes_yaml/dair_*.yaml), ego LiDAR frame
DAIR_RANGE = (-100.8, -40.0, -3.0, 100.8, 40.0, 1.0)
#: ranges of the visibility statistics (and of the thinning to ``max_gt_per_frame``)
VISIBILITY_RANGES = {"dair_range": DAIR_RANGE, "square_51m": (-51.2, -51.2, -3.0, 51.2, 51.2, 1.0)}
#: DAIR object type of each simulator vehicle kind
DAIR_TYPES = {"hatchback": "Car", "sedan": "Car", "suv": "Car", "van": "Van", "truck": "Truck"}
#: rotation of the vehicle LiDAR (x forward, y left) in the INS frame (x right, y forward)
LIDAR_IN_NOVATEL = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])

LAYOUT = {
    "name": "dair-v2x-c",
    "files": "cooperative/data_info.json, cooperative/label_world/<v>.json, vehicle-side/velodyne/<v>.pcd "
             "(binary), vehicle-side/calib/{lidar_to_novatel,novatel_to_world}/<v>.json, "
             "infrastructure-side/velodyne/<i>.pcd (ascii unless dair.infra_pcd_ascii is false), "
             "infrastructure-side/calib/virtuallidar_to_world/<i>.json, <split>.json (train, val = the "
             "validate split, test); <id>_object_ids.npy next to each pcd: int16 simulator vehicle id "
             "per point, -1 elsewhere",
    "agents": "vehicle side = the ego CAV 1000, infrastructure side = the RSU; other CAVs are traffic only",
    "frame_ids": "6 digits: vehicle dair.vehicle_frame_start + k, infrastructure dair.infra_frame_start + k, "
                 "k counting the frames of all splits in order",
    "frames": "points in each LiDAR's frame (x forward, z up); vehicle LiDAR -> world = "
              "novatel_to_world @ lidar_to_novatel; infrastructure LiDAR -> world = virtuallidar_to_world "
              "with system_error_offset delta_x / delta_y added to the translation; rotation 3x3, "
              "translation 3x1",
    "labels": "vehicles within label_radius of the vehicle LiDAR with >= 1 point from the vehicle or the "
              "infrastructure scan, ego excluded: type (Car / Van / Truck), world_8_points (DAIR corner "
              "order), 3d_dimensions, 3d_location (box centre), rotation (yaw, rad), system_error_offset, "
              "num_lidar_hits_per_agent {'0': vehicle, '1': infrastructure} (ours), sim_id, sim_type",
    "intensity": "0..255 (simulator intensity x 255, rounded)",
    "seeding": "as the opv2v layout (town / traffic / sensor streams per scenario); the system_error_offset "
               "of a scenario draws from SeedSequence([split.seed, i, crc32(split name)]) child 4",
}


def output_paths(cfg: SimConfig, root: Path) -> list[Path]:
    """Everything this layout writes under ``root`` (but data_protocol.yaml)."""
    return [root / "cooperative", root / "vehicle-side", root / "infrastructure-side",
            *(root / split_file(s.name) for s in cfg.splits)]


def frame_bases(cfg: SimConfig) -> dict[tuple[str, int], int]:
    """Index k of the first frame of every scenario (``(split name, scenario index)``)."""
    bases, k = {}, 0
    for split in cfg.splits:
        for i in range(split.scenarios):
            bases[(split.name, i)] = k
            k += split.frames
    v0, i0 = cfg.dair.vehicle_frame_start, cfg.dair.infra_frame_start
    if min(v0, i0) < 0 or max(v0, i0) + k > 1_000_000 or abs(i0 - v0) < k:
        raise ValueError(f"{k} frames do not fit the 6-digit vehicle / infrastructure frame ids "
                         f"(starts {cfg.dair.vehicle_frame_start} / {cfg.dair.infra_frame_start})")
    return bases


def lidar_to_novatel(sc: Scenario, cfg: SimConfig) -> np.ndarray:
    """The ego's fixed LiDAR -> INS mount (see the module docstring)."""
    m = np.eye(4)
    m[:3, :3] = LIDAR_IN_NOVATEL
    m[2, 3] = sc.agents[0].track.model.height / 2 + cfg.lidar.mount_above_roof
    return m


def draw_offset(cfg: SimConfig, split: SplitConfig, index: int) -> dict[str, float]:
    """The scenario's ``system_error_offset`` (the same for all its frames)."""
    rng = np.random.default_rng(scenario_seed(split, index).spawn(5)[4])
    with_offset = rng.random() < cfg.dair.offset_share
    deltas = rng.uniform(-cfg.dair.offset_max, cfg.dair.offset_max, 2)
    if not with_offset:
        deltas = np.zeros(2)
    return {"delta_x": round(float(deltas[0]), 3) + 0.0, "delta_y": round(float(deltas[1]), 3) + 0.0}


def world_8_points(entry: dict[str, Any]) -> np.ndarray:
    """[8, 3] world corners of an OPV2V-style vehicle entry, in DAIR's order."""
    pose = [*np.add(entry["location"], entry["center"]), *entry["angle"]]
    m = pose_to_matrix(pose)
    local = CORNER_SIGNS * np.asarray(entry["extent"], np.float64)
    return local @ m[:3, :3].T + m[:3, 3]


def label_object(vid: int, entry: dict[str, Any], offset: dict[str, float], vehicle_aid: int,
                 infra_aid: int) -> dict[str, Any]:
    """One cooperative label object of a vehicle entry of :func:`writer.simulate_frame`
    (``vehicle_aid`` / ``infra_aid``: the simulator ids of the two agents)."""
    length, width, height = (round(2 * float(e), 4) for e in entry["extent"])
    centre = np.add(entry["location"], entry["center"])
    yaw = math.radians(float(entry["angle"][1]))
    yaw = math.atan2(math.sin(yaw), math.cos(yaw))
    hits = entry["num_lidar_hits_per_agent"]
    return {
        "type": DAIR_TYPES[entry["type"]],
        "3d_dimensions": {"h": height, "w": width, "l": length},
        "3d_location": {"x": round(float(centre[0]), 4), "y": round(float(centre[1]), 4),
                        "z": round(float(centre[2]), 4)},
        "rotation": round(yaw, 6),
        "world_8_points": [[round(float(v), 4) + 0.0 for v in row] for row in world_8_points(entry)],
        "system_error_offset": dict(offset),
        "num_lidar_hits_per_agent": {str(VEHICLE_ID): int(hits.get(vehicle_aid, 0)),
                                     str(INFRA_ID): int(hits.get(infra_aid, 0))},
        "sim_id": int(vid),
        "sim_type": str(entry["type"]),
    }


def cooperative_rows(params_by_folder: dict[str, dict[str, Any]], ego: str, rsu: str,
                     lidar_range: tuple[float, ...]) -> list[dict[str, Any]]:
    """Visibility rows (:func:`stats.frame_visibility`) of the cooperative labels: the ego's
    vehicles with every corner in ``lidar_range`` (z widened as the reader does); ``fused``
    counts both scans, however far the RSU (no communication-range cut, as the reader)."""
    yamls = {ego: params_by_folder[ego], rsu: {**params_by_folder[rsu], "vehicles": {}}}
    return frame_visibility(yamls, tuple(label_limits(lidar_range)), com_range=math.inf, ego=ego)


def generate_dair_scenario(cfg: SimConfig, split: SplitConfig, index: int, root: Path, frame_base: int,
                           on_frame: Callable[[], None] | None = None) -> dict[str, Any]:
    """Simulate scenario ``index`` of ``split`` and write its frames (ids from ``frame_base``)
    in the DAIR-V2X-C layout under ``root``; returns a summary whose ``data_info`` holds the
    frames' ``data_info.json`` entries. Thinned to ``max_gt_per_frame`` boxes in
    :data:`DAIR_RANGE` as the OPV2V layout is in its range."""
    sc, _ = build_scenario(cfg, split, index)
    rsu = [a for a in sc.agents if a.kind == "rsu"]
    if not rsu:
        raise ValueError("the dair layout needs the roadside unit (traffic.rsu: true, no --no_rsu)")
    sc.agents = [sc.agents[0], rsu[0]]  # DAIR-V2X-C: one vehicle, one infrastructure
    offset = draw_offset(cfg, split, index)
    summary = write_thinned(
        cfg, sc, split, index,
        lambda s, cb: _write_dair_scenario(cfg, s, Path(root), cb, split, index, frame_base, offset),
        on_frame, "dair_range")
    summary["system_error_offset"] = offset
    return summary


def _write_calibration(root: Path, l2n: np.ndarray, veh_to_world: np.ndarray, inf_to_world: np.ndarray,
                       offset: dict[str, float], veh_id: str, inf_id: str) -> None:
    """The frame pair's three calibration files (rounded for stable bytes)."""
    write_json(root / VEHICLE_LIDAR_TO_NOVATEL.format(veh_id), {"transform": calib_json(l2n, rounded=True)})
    write_json(root / VEHICLE_NOVATEL_TO_WORLD.format(veh_id), calib_json(veh_to_world @ rigid_inverse(l2n), rounded=True))
    write_json(root / INFRA_LIDAR_TO_WORLD.format(inf_id), calib_json(written_infra_calib(inf_to_world, offset),
                                                                      rounded=True))


def _write_scans(cfg: SimConfig, root: Path, scans: dict[str, Any], sides: list[tuple[Any, str, bool]]) -> int:
    """Each (agent, pcd path, ascii) side's scan with 0..255 intensities (and its object ids); points written."""
    written = 0
    for agent, pcd_path, ascii_data in sides:
        scan = scans[agent.folder]
        points = scan.points.copy()
        points[:, 3] = np.round(points[:, 3] * 255.0)
        write_pcd(root / pcd_path, points, ascii_data)
        if cfg.write_object_ids:
            np.save(root / pcd_path.replace(".pcd", "_object_ids.npy"), scan.object_ids.astype(np.int16))
        written += len(points)
    return written


def _write_dair_scenario(cfg: SimConfig, sc: Scenario, root: Path, on_frame: Callable[[], None] | None,
                         split: SplitConfig, index: int, frame_base: int,
                         offset: dict[str, float]) -> dict[str, Any]:
    for folder in layout_folders(root):
        folder.mkdir(parents=True, exist_ok=True)
    ego, rsu = sc.agents
    world = static_world(sc)
    by_id = {tr.vid: tr for tr in sc.tracks}
    rng = sensor_rng(split, index)
    l2n = lidar_to_novatel(sc, cfg)
    vis = new_tally(VISIBILITY_RANGES)
    worst: list[dict[str, Any]] = []
    data_info: list[dict[str, Any]] = []
    points_total = 0
    for t in range(sc.frames):
        world.set_moving(moving_meshes(sc, t))
        params, scans = simulate_frame(cfg, sc, world, t, rng, by_id)
        veh_id = f"{cfg.dair.vehicle_frame_start + frame_base + t:06d}"
        inf_id = f"{cfg.dair.infra_frame_start + frame_base + t:06d}"
        entry = frame_entry(veh_id, inf_id, offset)
        _write_calibration(root, l2n, pose_to_matrix(params[ego.folder]["lidar_pose"]),
                           pose_to_matrix(params[rsu.folder]["lidar_pose"]), offset, veh_id, inf_id)
        write_json(root / LABEL_WORLD.format(veh_id), [label_object(vid, v, offset, ego.aid, rsu.aid)
                                                      for vid, v in params[ego.folder]["vehicles"].items()])
        points_total += _write_scans(cfg, root, scans, [(ego, entry["vehicle_pointcloud_path"], False),
                                                        (rsu, entry["infrastructure_pointcloud_path"],
                                                         cfg.dair.infra_pcd_ascii)])
        data_info.append(entry)
        for key, lidar_range in VISIBILITY_RANGES.items():
            rows = cooperative_rows(params, ego.folder, rsu.folder, lidar_range)
            if add_to_tally(vis, key, rows) and key == "dair_range":
                worst = rows
        if on_frame is not None:
            on_frame()
    first, last = frame_base, frame_base + sc.frames - 1
    return {"scenario": f"{split.name}/scenario_{index:03d}", "frames": sc.frames,
            "agents": [ego.aid, rsu.aid],
            "vehicle_frames": [f"{cfg.dair.vehicle_frame_start + first:06d}",
                               f"{cfg.dair.vehicle_frame_start + last:06d}"],
            "infrastructure_frames": [f"{cfg.dair.infra_frame_start + first:06d}",
                                      f"{cfg.dair.infra_frame_start + last:06d}"],
            "points_per_scan": round(points_total / max(1, 2 * sc.frames), 1), **sc.info,
            "visibility": vis, "_worst": worst, "data_info": data_info}


def finish_dataset(cfg: SimConfig, root: Path, summaries: dict[str, list[dict[str, Any]]]) -> None:
    """Write ``cooperative/data_info.json`` and the split files from the scenario summaries
    (``{split name: [summary of scenario 0, 1, ...]}``); pops their ``data_info``."""
    info: list[dict[str, Any]] = []
    for split in cfg.splits:
        ids = []
        for s in summaries[split.name]:
            entries = s.pop("data_info")
            info += entries
            ids += [Path(e["vehicle_pointcloud_path"]).stem for e in entries]
        write_json(root / split_file(split.name), ids)
    (root / DATA_INFO).parent.mkdir(parents=True, exist_ok=True)
    write_json(root / DATA_INFO, info)

