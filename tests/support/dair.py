"""A tiny DAIR-V2X-C (cooperative) folder written by tests, and matching shrunken hypes.

Helper module imported by tests (not a test file). Layout (``root`` = the DAIR-V2X-C
root, ``<v>`` / ``<i>`` = vehicle / infrastructure frame ids, which differ, as in DAIR)::

    root/cooperative/data_info.json                       frame pairs
    root/cooperative/label_world/<v>.json                 world-frame boxes
    root/vehicle-side/velodyne/<v>.pcd                    x y z intensity, binary
    root/vehicle-side/calib/lidar_to_novatel/<v>.json     {"transform": {rotation, translation}}
    root/vehicle-side/calib/novatel_to_world/<v>.json     {rotation, translation}
    root/infrastructure-side/velodyne/<i>.pcd             x y z intensity, ascii
    root/infrastructure-side/calib/virtuallidar_to_world/<i>.json
    root/train.json, root/val.json                        lists of vehicle frame ids
    root/fixture_truth.json                               for tests only (see below)

The geometry is chosen so that any mistake in the calib chains shows: the vehicle LiDAR
-> novatel rotation is about 90 degrees of yaw plus a few degrees of roll and pitch, the
novatel -> world rotation makes up the rest, so that the LiDAR's own world attitude is
the ego's yaw plus a small tilt (0.3 degrees roll, -0.4 pitch); the world coordinates are
large (x ~ 2300 m, y ~ 1200 m, ground at z = 20 m); the infrastructure calib file holds
the true translation minus ``system_error_offset`` (0.6-0.9 m in x, -0.5 to -0.3 m in y),
so the offset must be added back. Rotations are written as 3x3 lists and translations
as 3x1 (``[[x], [y], [z]]``), as DAIR does.

Each frame has 6-8 cars (types Car, Van, Truck) whose whole boxes stay inside the tiny
configs' label range ([-25.6, 25.6] x [-12.8, 12.8] in the ego frame) and one car beyond
it (ego x ~ 40 m, seen by the infrastructure), which the dataset must leave out. Labels
hold ``type``, ``world_8_points`` (DAIR's corner order: bottom (+l,+w), (+l,-w), (-l,-w),
(-l,+w), then the top face), ``3d_dimensions``, ``3d_location`` (box centre),
``rotation`` (world yaw, radians) and ``system_error_offset``. Point clouds: points on
the faces of each car within 50 m that face the sensor (plus the roof), and on the
ground (minus the footprints), ~1 cm noise, intensity 0..255; no occlusion. Next to each
``.pcd``, ``<id>_object_ids.npy`` gives, per point in file order, the label index of the
car it was sampled on (-1 for ground).

``fixture_truth.json``: ``{<v>: {"infrastructure_frame": <i>,
"vehicle_lidar_to_world": 4x4, "infrastructure_lidar_to_world": 4x4,
"in_range_ids": [...]}}`` with the true poses and the label indices placed inside the
label range.

Everything is drawn from ``numpy.random.default_rng(seed)``: deterministic per seed.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from revqom_plugin.formats.dair import (
    DATA_INFO,
    INFRA_LIDAR_TO_WORLD,
    LABEL_WORLD,
    VEHICLE_LIDAR_TO_NOVATEL,
    VEHICLE_NOVATEL_TO_WORLD,
    calib_json,
    frame_entry,
    layout_folders,
    write_json,
    write_pcd,
    written_infra_calib,
)
from support.opv2v import _box_surface_points, installed_opencood_hypes, set_tiny_grid

#: the tiny configs' range: x +-25.6 m, y +-12.8 m (128 x 64 pillars of 0.4 m)
TINY_RANGE = (25.6, 12.8)
#: vehicle LiDAR height above the ground, metres
VEHICLE_LIDAR_HEIGHT = 1.7
#: infrastructure LiDAR height above the ground, metres
INFRA_LIDAR_HEIGHT = 5.5
#: world height of the (flat) ground, metres
GROUND_Z = 20.0
FRAME_DT = 0.1

_HYPES_FILES = {
    "point_pillar_intermediate": "point_pillar_intermediate_fusion.yaml",
    "point_pillar_fcooper": "point_pillar_fcooper.yaml",
}


def rot_x(deg: float) -> np.ndarray:
    c, s = np.cos(np.radians(deg)), np.sin(np.radians(deg))
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(deg: float) -> np.ndarray:
    c, s = np.cos(np.radians(deg)), np.sin(np.radians(deg))
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(deg: float) -> np.ndarray:
    c, s = np.cos(np.radians(deg)), np.sin(np.radians(deg))
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rigid(rotation: np.ndarray, translation: Any) -> np.ndarray:
    matrix = np.eye(4)
    matrix[:3, :3] = rotation
    matrix[:3, 3] = np.asarray(translation, dtype=np.float64).reshape(3)
    return matrix


def dair_8_points(center_bottom: np.ndarray, yaw_deg: float, lwh: np.ndarray) -> np.ndarray:
    """DAIR corner order of a box standing on ``center_bottom`` (world), [8, 3]."""
    l, w, h = lwh
    local = np.array([[l / 2, w / 2, 0], [l / 2, -w / 2, 0], [-l / 2, -w / 2, 0], [-l / 2, w / 2, 0],
                      [l / 2, w / 2, h], [l / 2, -w / 2, h], [-l / 2, -w / 2, h], [-l / 2, w / 2, h]])
    return local @ rot_z(yaw_deg).T + center_bottom


def _place_cars(rng: np.random.Generator, ego_xy: np.ndarray, ego_yaw: float, infra_xy: np.ndarray,
                frames: int) -> list[dict]:
    """World trajectories of the cars: 6-8 inside the label range, one beyond it."""
    cars: list[dict] = []
    half_x, half_y = TINY_RANGE
    ego_rot = rot_z(ego_yaw)[:2, :2]
    n_inside = int(rng.integers(6, 9))
    for _ in range(20000):
        if len(cars) == n_inside + 1:
            break
        outside = len(cars) == n_inside
        kind = rng.choice(["Car", "Car", "Car", "Van", "Truck"])
        if kind == "Truck":
            lwh = np.array([rng.uniform(5.5, 7.0), rng.uniform(2.2, 2.5), rng.uniform(2.4, 2.6)])
        elif kind == "Van":
            lwh = np.array([rng.uniform(4.6, 5.2), rng.uniform(1.9, 2.1), rng.uniform(1.8, 2.1)])
        else:
            lwh = np.array([rng.uniform(3.9, 4.9), rng.uniform(1.7, 2.0), rng.uniform(1.4, 1.7)])
        if outside:
            local = np.array([rng.uniform(38.0, 42.0), rng.uniform(-6.0, 6.0)])
        else:
            local = np.array([rng.uniform(-half_x + 4.5, half_x - 4.5), rng.uniform(-half_y + 3.5, half_y - 3.5)])
        headings = [0.0, 180.0] if kind == "Truck" else [0.0, 180.0, 90.0, -90.0]
        yaw = float(ego_yaw + rng.choice(headings) + rng.uniform(-25.0, 25.0))
        speed = float(rng.uniform(0.0, 2.0))
        start = ego_xy + ego_rot @ local
        heading = rot_z(yaw)[:2, 0]
        xy = start[None] + np.arange(frames)[:, None] * FRAME_DT * speed * heading[None]
        radius = 0.5 * float(np.hypot(lwh[0], lwh[1]))
        # clear of the ego (origin), the infrastructure pole and the other cars
        if np.min(np.linalg.norm(xy - ego_xy, axis=1)) < radius + 3.5:
            continue
        if np.min(np.linalg.norm(xy - infra_xy, axis=1)) < radius + 2.0:
            continue
        if any(np.min(np.linalg.norm(xy - c["xy"], axis=1)) < radius + c["radius"] + 0.8 for c in cars):
            continue
        if not outside:  # every corner inside the label range at every frame (ego is static-ish)
            corners = np.concatenate([dair_8_points(np.array([*p, 0.0]), yaw, lwh)[:4, :2] for p in xy])
            local_c = (corners - ego_xy) @ ego_rot
            if np.any(np.abs(local_c[:, 0]) > half_x - 1.0) or np.any(np.abs(local_c[:, 1]) > half_y - 1.0):
                continue
        cars.append({"xy": xy, "yaw": yaw, "lwh": lwh, "type": str(kind), "radius": radius,
                     "inside": not outside})
    else:  # pragma: no cover - the area is large enough
        raise RuntimeError("could not place the cars")
    return cars


def _scan(rng: np.random.Generator, sensor_to_world: np.ndarray, cars: list[dict], t: int,
          n_ground: int) -> tuple[np.ndarray, np.ndarray]:
    """Points [N, 4] in the sensor frame (intensity 0..255) and label ids [N] at frame t."""
    sensor = sensor_to_world[:3, 3]
    world, ids, intensity = [], [], []
    for index, car in enumerate(cars):
        bottom = np.array([*car["xy"][t], GROUND_Z])
        dist = float(np.linalg.norm(bottom[:2] - sensor[:2]))
        if dist > 50.0:
            continue
        rot = rot_z(car["yaw"])
        half = np.array(car["lwh"]) / 2.0
        n = int(np.clip(4000.0 / max(dist, 4.0), 40, 400))
        local_sensor = rot.T @ (sensor - bottom)
        local = _box_surface_points(rng, half, local_sensor, n)  # z from 0 to h
        world.append(local @ rot.T + bottom)
        ids.append(np.full(n, index, dtype=np.int64))
        intensity.append(rng.uniform(80.0, 240.0, n))
    radius = 2.0 + 40.0 * rng.random(n_ground) ** 1.5
    angle = rng.uniform(-np.pi, np.pi, n_ground)
    ground = np.stack([sensor[0] + radius * np.cos(angle), sensor[1] + radius * np.sin(angle),
                       np.full(n_ground, GROUND_Z)], axis=1)
    keep = np.ones(n_ground, dtype=bool)
    for car in cars:
        local = (ground[:, :2] - car["xy"][t]) @ rot_z(car["yaw"])[:2, :2]
        keep &= ~((np.abs(local[:, 0]) <= car["lwh"][0] / 2 + 0.1) & (np.abs(local[:, 1]) <= car["lwh"][1] / 2 + 0.1))
    world.append(ground[keep])
    ids.append(np.full(int(keep.sum()), -1, dtype=np.int64))
    intensity.append(rng.uniform(5.0, 60.0, int(keep.sum())))
    world = np.concatenate(world)
    world = world + rng.normal(0.0, 0.01, world.shape)
    to_sensor = np.linalg.inv(sensor_to_world)
    local = world @ to_sensor[:3, :3].T + to_sensor[:3, 3]
    return np.concatenate([local, np.concatenate(intensity)[:, None]], axis=1), np.concatenate(ids)


def write_tiny_dair(root: Path, frames: int = 3, seed: int = 0) -> Path:
    """Write a tiny DAIR-V2X-C folder under ``root`` and return ``root``.

    ``frames`` frame pairs (vehicle ids 000010, 000011, ...; infrastructure ids 000500,
    ...); ``train.json`` lists all but the last vehicle frame id, ``val.json`` the last
    (both the first when ``frames == 1``). See the module docstring for the contents.
    """
    if frames < 1:
        raise ValueError("frames must be >= 1")
    rng = np.random.default_rng(seed)
    root = Path(root)
    for folder in layout_folders(root):
        folder.mkdir(parents=True, exist_ok=True)

    origin = np.array([2300.0, 1200.0]) + rng.uniform(-50.0, 50.0, 2)
    ego_yaw0 = float(rng.uniform(-180.0, 180.0))
    ego_speed = float(rng.uniform(1.0, 3.0))
    # the infrastructure pole, about 8 m ahead and 15 m to the left of the ego at t = 0
    infra_xy = origin + rot_z(ego_yaw0)[:2, :2] @ np.array([8.0, 15.0])
    infra_yaw = float(rng.uniform(-180.0, 180.0))
    infra_to_world = rigid(rot_z(infra_yaw) @ rot_x(0.2) @ rot_y(-0.15), [*infra_xy, GROUND_Z + INFRA_LIDAR_HEIGHT])
    # fixed LiDAR -> novatel mount: ~90 degrees yaw, a few degrees of roll and pitch
    lidar_to_novatel = rigid(rot_z(90.0) @ rot_y(2.5) @ rot_x(-1.5), [0.35, -1.2, 0.9])
    cars = _place_cars(rng, origin, ego_yaw0, infra_xy, frames)

    data_info, truth, ids = [], {}, []
    for t in range(frames):
        veh_id, inf_id = f"{10 + t:06d}", f"{500 + t:06d}"
        ids.append(veh_id)
        ego_yaw = ego_yaw0 + 0.5 * t
        ego_xy = origin + t * FRAME_DT * ego_speed * rot_z(ego_yaw0)[:2, 0]
        veh_to_world = rigid(rot_z(ego_yaw) @ rot_x(0.3) @ rot_y(-0.4), [*ego_xy, GROUND_Z + VEHICLE_LIDAR_HEIGHT])
        novatel_to_world = veh_to_world @ np.linalg.inv(lidar_to_novatel)
        offset = {"delta_x": float(rng.uniform(0.6, 0.9)), "delta_y": float(rng.uniform(-0.5, -0.3))}
        write_json(root / VEHICLE_LIDAR_TO_NOVATEL.format(veh_id), {"transform": calib_json(lidar_to_novatel)})
        write_json(root / VEHICLE_NOVATEL_TO_WORLD.format(veh_id), calib_json(novatel_to_world))
        write_json(root / INFRA_LIDAR_TO_WORLD.format(inf_id), calib_json(written_infra_calib(infra_to_world, offset)))

        labels = []
        for car in cars:
            bottom = np.array([*car["xy"][t], GROUND_Z])
            l, w, h = (float(v) for v in car["lwh"])
            labels.append({
                "type": car["type"],
                "3d_dimensions": {"h": h, "w": w, "l": l},
                "3d_location": {"x": float(bottom[0]), "y": float(bottom[1]), "z": float(bottom[2] + h / 2)},
                "rotation": float(np.radians(car["yaw"])),
                "world_8_points": dair_8_points(bottom, car["yaw"], car["lwh"]).tolist(),
                "system_error_offset": offset,
            })
        write_json(root / LABEL_WORLD.format(veh_id), labels)

        entry = frame_entry(veh_id, inf_id, offset)
        for path_key, sensor_to_world, ascii_data in (("vehicle_pointcloud_path", veh_to_world, False),
                                                      ("infrastructure_pointcloud_path", infra_to_world, True)):
            points, point_ids = _scan(rng, sensor_to_world, cars, t, n_ground=1500)
            write_pcd(root / entry[path_key], points, ascii_data=ascii_data)
            np.save(root / entry[path_key].replace(".pcd", "_object_ids.npy"), point_ids)
        data_info.append(entry)
        truth[veh_id] = {
            "infrastructure_frame": inf_id,
            "vehicle_lidar_to_world": veh_to_world.tolist(),
            "infrastructure_lidar_to_world": infra_to_world.tolist(),
            "in_range_ids": [i for i, car in enumerate(cars) if car["inside"]],
        }
    write_json(root / DATA_INFO, data_info)
    write_json(root / "train.json", ids[:-1] if frames > 1 else ids)
    write_json(root / "val.json", ids[-1:])
    write_json(root / "fixture_truth.json", truth)
    return root


def tiny_dair_hypes(root: Path, core_method: str = "point_pillar_intermediate") -> dict[str, Any]:
    """OpenCOOD's shipped hypes for ``core_method``, on the tiny DAIR folder ``root``.

    Loaded with ``opencood.hypes_yaml.yaml_utils.load_yaml`` (which runs
    ``load_point_pillar_params``), then: ``fusion.core_method:
    IntermediateFusionDatasetDAIR`` with ``proj_first: true``; ``data_dir = root``,
    ``root_dir = root/train.json``, ``validate_dir = root/val.json``; range
    [-25.6, -12.8, -3, 25.6, 12.8, 1] at 0.4 m pillars (128 x 64 grid, final maps
    64 x 32), 16 points per pillar, 4096 / 8192 pillars, DAIR's anchor size (4.5 x 2 x
    1.56), ``max_cav`` 2, batch size 2, one conv per backbone stage; then
    ``load_point_pillar_params`` again so that ``grid_size`` and ``anchor_args`` match.
    """
    hypes = installed_opencood_hypes(core_method, _HYPES_FILES)
    root = Path(root)
    half_x, half_y = TINY_RANGE
    lidar_range = [-half_x, -half_y, -3.0, half_x, half_y, 1.0]
    voxel_size = [0.4, 0.4, 4.0]

    hypes["name"] = f"dair_{core_method}_tiny"
    hypes["data_dir"] = str(root)
    hypes["root_dir"] = str(root / "train.json")
    hypes["validate_dir"] = str(root / "val.json")
    hypes["fusion"] = {"core_method": "IntermediateFusionDatasetDAIR",
                       "args": {"proj_first": True, "clip_pc": False}}
    train = hypes["train_params"]
    train.update(batch_size=2, epoches=1, eval_freq=1, save_freq=1, num_workers=0, max_cav=2)

    args = set_tiny_grid(hypes, lidar_range, voxel_size)
    post = hypes["postprocess"]
    post["anchor_args"].update(l=4.5, w=2.0, h=1.56)
    if "max_cav" in args:
        args["max_cav"] = 2
    from opencood.hypes_yaml import yaml_utils

    hypes = yaml_utils.load_point_pillar_params(hypes)
    anchor = post["anchor_args"]
    assert (anchor["W"], anchor["H"]) == (128, 64), (anchor["W"], anchor["H"])
    return hypes
