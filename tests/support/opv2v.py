"""A tiny OPV2V-format dataset written by tests, and matching shrunken OpenCOOD hypes.

Helper module imported by tests (not a test file).

Layout, exactly as OpenCOOD's ``BaseDataset`` reads it::

    root/<split>/<scenario>/<cav_id>/<6-digit timestamp>.pcd
    root/<split>/<scenario>/<cav_id>/<6-digit timestamp>.yaml

Each yaml holds ``lidar_pose`` and ``true_ego_pos`` / ``predicted_ego_pos``
([x, y, z, roll, yaw, pitch], degrees, CARLA world), ``ego_speed`` (km/h) and
``vehicles: {global id: {location, center, angle [roll, yaw, pitch], extent (half
sizes), speed}}`` listing every other vehicle of the scene, other CAVs included (never
the CAV itself), with ``location`` on the ground and ``center = [0, 0, h/2]``, so the
box centre is ``location + center``. The ``.pcd`` holds points in the sensor frame with
the intensity in ``colors[:, 0]``: points on the faces of every vehicle that face the
sensor (plus the roof) and on the flat ground (z = 0 in the world, minus the footprints
of vehicles). Next to each scan, ``<timestamp>_object_ids.npy`` (int64, one entry per
point in file order; -1 for ground) records which vehicle each point was sampled on;
OpenCOOD only lists ``.yaml`` files, so it ignores these.

Poses have zero roll and pitch (flat world). CAV folder names are 4-digit global ids,
so OpenCOOD's string sort makes the first CAV the ego. Everything is drawn from
``numpy.random.default_rng`` seeded by (seed, split): deterministic per seed, and the
splits differ.
"""

from __future__ import annotations

import copy
import zlib
from pathlib import Path
from typing import Any

import numpy as np
import yaml

#: lidar mount height above the ground (OPV2V: about 1.9 m)
LIDAR_HEIGHT = 1.9
#: 10 Hz; OPV2V timestamps advance by 2
FRAME_DT = 0.1
#: half range of the tiny configs, metres
TINY_RANGE = 25.6

_HYPES_FILES = {
    "point_pillar_intermediate": "point_pillar_intermediate_fusion.yaml",
    "point_pillar_fcooper": "point_pillar_fcooper.yaml",
    "point_pillar_v2vnet": "point_pillar_v2vnet.yaml",
}


def _rot_z(yaw_deg: float) -> np.ndarray:
    c, s = np.cos(np.radians(yaw_deg)), np.sin(np.radians(yaw_deg))
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _sample_vehicle_size(rng: np.random.Generator) -> np.ndarray:
    """Half sizes [l/2, w/2, h/2]: cars, with an occasional van."""
    if rng.random() < 0.12:
        return np.array([rng.uniform(2.4, 2.8), rng.uniform(1.0, 1.1), rng.uniform(1.0, 1.3)])
    return np.array([rng.uniform(1.95, 2.55), rng.uniform(0.875, 1.025), rng.uniform(0.7, 0.875)])


def _trajectory(rng: np.random.Generator, start: np.ndarray, frames: int, max_speed: float) -> dict:
    yaw = float(rng.uniform(-180.0, 180.0))
    speed = float(rng.uniform(0.0, max_speed))
    heading = np.array([np.cos(np.radians(yaw)), np.sin(np.radians(yaw))])
    xy = start[None, :] + np.arange(frames)[:, None] * FRAME_DT * speed * heading[None, :]
    yaw_rate = float(rng.uniform(-5.0, 5.0))  # degrees per frame: cars turn a little
    return {"xy": xy, "yaw": yaw + yaw_rate * np.arange(frames), "speed": speed}


def _clear_of(xy: np.ndarray, others: list[dict], min_dist: float) -> bool:
    return all(np.min(np.linalg.norm(xy - o["xy"], axis=1)) >= min_dist for o in others)


def _build_scenario(rng: np.random.Generator, frames: int, cavs: int, id_base: int) -> list[dict]:
    """World trajectories of the CAVs (first ``cavs`` entries) and the other cars."""
    agents: list[dict] = []
    origin = rng.uniform(-150.0, 150.0, 2)
    for j in range(cavs):
        for _ in range(1000):
            start = origin if j == 0 else origin + rng.uniform(-18.0, 18.0, 2)
            traj = _trajectory(rng, start, frames, max_speed=6.0)
            if _clear_of(traj["xy"], agents, 8.0):
                break
        else:  # pragma: no cover - the area is large enough
            raise RuntimeError("could not place the CAVs")
        traj.update(id=id_base + j, extent=_sample_vehicle_size(rng), cav=True)
        agents.append(traj)
    n_cars = int(rng.integers(6, 13))
    placed = 0
    for _ in range(5000):
        if placed == n_cars:
            break
        traj = _trajectory(rng, origin + rng.uniform(-21.0, 21.0, 2), frames, max_speed=5.0)
        # keep whole boxes inside the ego's tiny range at every frame (GT needs 8 corners)
        ego = agents[0]
        in_ego = [(_rot_z(ego["yaw"][t])[:2, :2].T @ (traj["xy"][t] - ego["xy"][t])) for t in range(frames)]
        if np.max(np.abs(in_ego)) > 21.0 or not _clear_of(traj["xy"], agents, 7.0):
            continue
        traj.update(id=id_base + 100 + placed, extent=_sample_vehicle_size(rng), cav=False)
        agents.append(traj)
        placed += 1
    return agents


def _box_surface_points(rng: np.random.Generator, extent: np.ndarray, sensor_local: np.ndarray,
                        n: int) -> np.ndarray:
    """``n`` points on the faces of a box (local frame, z from 0 to 2*ext_z) seen from the sensor."""
    ex, ey, ez = extent
    # faces: (axis, sign, area); the bottom face is never seen
    faces = [(0, 1.0, 4 * ey * ez), (0, -1.0, 4 * ey * ez), (1, 1.0, 4 * ex * ez),
             (1, -1.0, 4 * ex * ez), (2, 1.0, 4 * ex * ey)]
    half = np.array([ex, ey, ez])
    centre = np.array([0.0, 0.0, ez])
    visible = [f for f in faces if (sensor_local[f[0]] - centre[f[0]]) * f[1] > half[f[0]]]
    if not visible:  # pragma: no cover - the sensor is never inside a box
        visible = faces[-1:]
    areas = np.array([f[2] for f in visible])
    choice = rng.choice(len(visible), size=n, p=areas / areas.sum())
    pts = rng.uniform(-1.0, 1.0, (n, 3)) * half
    for i, (axis, sign, _) in enumerate(visible):
        pts[choice == i, axis] = sign * half[axis]
    return pts + centre


def _scan(rng: np.random.Generator, agents: list[dict], cav: dict, t: int) -> tuple[np.ndarray, np.ndarray]:
    """Points [N, 4] (sensor frame xyz, intensity) and object ids [N] for one CAV at frame t."""
    sensor_world = np.array([*cav["xy"][t], LIDAR_HEIGHT])
    world_to_sensor = _rot_z(cav["yaw"][t]).T
    xyz, ids, intensity = [], [], []
    footprints = []
    for other in agents:
        centre_xy = other["xy"][t]
        rot = _rot_z(other["yaw"][t])
        footprints.append((centre_xy, rot, other["extent"]))
        if other is cav:
            continue
        dist = float(np.linalg.norm(centre_xy - sensor_world[:2]))
        if dist > 45.0:
            continue
        n = int(np.clip(3000.0 / max(dist, 4.0), 25, 300))
        local_sensor = rot.T @ (sensor_world - np.array([*centre_xy, 0.0]))
        local = _box_surface_points(rng, other["extent"], local_sensor, n)
        world = local @ rot.T + np.array([*centre_xy, 0.0])
        xyz.append(world)
        ids.append(np.full(n, other["id"], dtype=np.int64))
        intensity.append(rng.uniform(0.3, 0.95, n))
    # ground: denser near the sensor, nothing under vehicles
    n_ground = 1800
    radius = 3.0 + 37.0 * rng.random(n_ground) ** 1.5
    angle = rng.uniform(-np.pi, np.pi, n_ground)
    ground = np.stack([sensor_world[0] + radius * np.cos(angle),
                       sensor_world[1] + radius * np.sin(angle), np.zeros(n_ground)], 1)
    keep = np.ones(n_ground, dtype=bool)
    for centre_xy, rot, extent in footprints:
        local = (ground[:, :2] - centre_xy) @ rot[:2, :2]
        keep &= ~((np.abs(local[:, 0]) <= extent[0] + 0.1) & (np.abs(local[:, 1]) <= extent[1] + 0.1))
    ground = ground[keep]
    ground[:, 2] += rng.normal(0.0, 0.02, len(ground))
    xyz.append(ground)
    ids.append(np.full(len(ground), -1, dtype=np.int64))
    intensity.append(rng.uniform(0.05, 0.3, len(ground)))
    world = np.concatenate(xyz)
    world += rng.normal(0.0, 0.01, world.shape)  # ~1 cm range noise
    sensor = (world - sensor_world) @ world_to_sensor.T
    points = np.concatenate([sensor, np.concatenate(intensity)[:, None]], 1)
    return points, np.concatenate(ids)


def _pose(xy: np.ndarray, z: float, yaw: float) -> list[float]:
    return [float(xy[0]), float(xy[1]), float(z), 0.0, float(yaw), 0.0]


def _write_pcd(path: Path, points: np.ndarray) -> None:
    import open3d as o3d

    pcd = o3d.geometry.PointCloud()
    pcd.points = o3d.utility.Vector3dVector(points[:, :3].astype(np.float64))
    pcd.colors = o3d.utility.Vector3dVector(np.repeat(points[:, 3:4], 3, axis=1).astype(np.float64))
    if not o3d.io.write_point_cloud(str(path), pcd):
        raise OSError(f"open3d could not write {path}")


def write_tiny_opv2v(root: Path, split: str = "train", scenarios: int = 1, frames: int = 3,
                     cavs: int = 2, seed: int = 0) -> Path:
    """Write a tiny OPV2V-format split under ``root/split`` and return that folder.

    Each scenario has ``cavs`` CAVs within about 25 m of each other (well inside
    OpenCOOD's 70 m communication range) and 6-12 other cars placed so that their whole
    boxes stay within 21 m of the ego (inside the tiny configs' +-25.6 m range) at every
    frame; everything moves a little (<= 6 m/s, a few degrees of yaw per frame) between
    the ``frames`` timestamps. A scan has about 2-4 thousand points.
    """
    if cavs < 1 or frames < 1 or scenarios < 1:
        raise ValueError("scenarios, frames and cavs must be >= 1")
    rng = np.random.default_rng([seed, zlib.crc32(split.encode())])
    split_dir = Path(root) / split
    for s in range(scenarios):
        agents = _build_scenario(rng, frames, cavs, id_base=1000 + 200 * s)
        scenario_dir = split_dir / f"2021_01_{seed % 100:02d}_00_00_{s:02d}"
        for cav in agents[:cavs]:
            cav_dir = scenario_dir / str(cav["id"])
            cav_dir.mkdir(parents=True, exist_ok=True)
            for t in range(frames):
                stamp = f"{68 + 2 * t:06d}"
                vehicles = {
                    int(o["id"]): {
                        "angle": [0.0, float(o["yaw"][t]), 0.0],
                        "center": [0.0, 0.0, float(o["extent"][2])],
                        "extent": [float(v) for v in o["extent"]],
                        "location": [float(o["xy"][t][0]), float(o["xy"][t][1]), 0.0],
                        "speed": float(o["speed"] * 3.6),
                    }
                    for o in agents if o is not cav
                }
                ego_pos = _pose(cav["xy"][t], 0.0, cav["yaw"][t])
                params = {
                    "ego_speed": float(cav["speed"] * 3.6),
                    "lidar_pose": _pose(cav["xy"][t], LIDAR_HEIGHT, cav["yaw"][t]),
                    "predicted_ego_pos": list(ego_pos),
                    "true_ego_pos": ego_pos,
                    "vehicles": vehicles,
                }
                with open(cav_dir / f"{stamp}.yaml", "w", encoding="utf-8") as f:
                    yaml.safe_dump(params, f, default_flow_style=None)
                points, ids = _scan(rng, agents, cav, t)
                _write_pcd(cav_dir / f"{stamp}.pcd", points)
                np.save(cav_dir / f"{stamp}_object_ids.npy", ids)
    return split_dir


def set_tiny_grid(hypes: dict, lidar_range: list[float], voxel_size: list[float]) -> dict:
    """Point ``hypes`` (pre-processing, anchors, ground-truth range, model) at a small grid of
    ``lidar_range`` (metres) and ``voxel_size`` pillars, one conv per backbone stage; the
    model's ``args``."""
    pre = hypes["preprocess"]
    pre["cav_lidar_range"] = list(lidar_range)
    pre["args"].update(voxel_size=list(voxel_size), max_points_per_voxel=16,
                       max_voxel_train=4096, max_voxel_test=8192)
    post = hypes["postprocess"]
    post["anchor_args"]["cav_lidar_range"] = list(lidar_range)
    post["gt_range"] = list(lidar_range)
    args = hypes["model"]["args"]
    args["voxel_size"] = list(voxel_size)
    args["lidar_range"] = list(lidar_range)
    args["base_bev_backbone"]["layer_nums"] = [1, 1, 1]
    return args


def installed_opencood_hypes(core_method: str, files: dict[str, str]) -> dict:
    """The installed OpenCOOD's own hypes file ``files[core_method]``, read by OpenCOOD's
    ``load_yaml`` (shims applied), deep-copied (YAML anchors share lists between sections)."""
    from revqom_plugin.opencood.shims import apply_compat_shims

    apply_compat_shims()
    import opencood.hypes_yaml as hypes_pkg
    from opencood.hypes_yaml import yaml_utils

    if core_method not in files:
        raise ValueError(f"no shipped hypes for {core_method!r}; known: {sorted(files)}")
    return copy.deepcopy(yaml_utils.load_yaml(str(Path(hypes_pkg.__file__).parent / files[core_method])))


def tiny_hypes(core_method: str, root: Path) -> dict[str, Any]:
    """OpenCOOD's shipped hypes for ``core_method``, shrunk for one fast CPU step.

    Loaded with ``opencood.hypes_yaml.yaml_utils.load_yaml`` (which runs the file's
    ``yaml_parser``, ``load_point_pillar_params``), then: range
    [-25.6, -25.6, -3, 25.6, 25.6, 1] at 0.4 m pillars (128 x 128 grid; the final maps
    are 64 x 64 for attentive fusion / F-Cooper and 32 x 32 for V2VNet), 16 points per
    pillar, 4096 / 8192 pillars (train / test), batch size 2, 1 epoch, one conv per
    backbone stage (``layer_nums [1, 1, 1]``; channel counts unchanged, so 384 channels
    before and 256 after ``shrink_conv``), V2VNet's ConvGRU sized to the 32 x 32 map,
    ``root/train`` and ``root/validate`` as data folders. ``load_point_pillar_params`` is
    run again so that ``grid_size`` and ``anchor_args`` (W, H, D, vw, vh, vd) match.
    ``postprocess.gt_range`` (read by OpenCOOD main) is set to the same range;
    ``train_params.num_workers = 0`` is a hint for our own training loop (OpenCOOD's
    ``train.py`` hard-codes its DataLoader workers).
    """
    hypes = installed_opencood_hypes(core_method, _HYPES_FILES)
    root = Path(root)
    lidar_range = [-TINY_RANGE, -TINY_RANGE, -3.0, TINY_RANGE, TINY_RANGE, 1.0]
    voxel_size = [0.4, 0.4, 4.0]

    hypes["name"] = f"{core_method}_tiny"
    hypes["root_dir"] = str(root / "train")
    hypes["validate_dir"] = str(root / "validate")
    train = hypes["train_params"]
    train.update(batch_size=2, epoches=1, eval_freq=1, save_freq=1, num_workers=0)
    hypes["fusion"]["args"] = {"proj_first": True}

    args = set_tiny_grid(hypes, lidar_range, voxel_size)
    if "max_cav" in args:
        train["max_cav"] = args["max_cav"]
    grid = int(round(2 * TINY_RANGE / voxel_size[0]))
    if "v2vfusion" in args:
        fusion = args["v2vfusion"]
        fusion["voxel_size"] = list(voxel_size)
        fusion["conv_gru"]["H"] = fusion["conv_gru"]["W"] = grid // fusion["downsample_rate"]

    from opencood.hypes_yaml import yaml_utils

    hypes = yaml_utils.load_point_pillar_params(hypes)
    anchors = hypes["postprocess"]["anchor_args"]
    stride = anchors["feature_stride"]
    assert anchors["W"] == anchors["H"] == grid
    assert (grid // stride) % 4 == 0, "final feature map must be divisible by 4"
    return hypes


def tiny_where2comm_hypes(root: Path, multi_scale: bool, revqom: bool) -> dict:
    """tiny_hypes('point_pillar_fcooper') turned into main's point_pillar_where2comm layout."""
    hypes = copy.deepcopy(tiny_hypes("point_pillar_fcooper", root))
    hypes["name"] = "point_pillar_where2comm_tiny"
    hypes["model"]["core_method"] = "point_pillar_where2comm"
    hypes["postprocess"]["anchor_args"]["feature_stride"] = 4
    args = hypes["model"]["args"]
    args["head_dim"] = 256
    args["shrink_header"] = {"kernal_size": [3], "stride": [2], "padding": [1], "dim": [256], "input_dim": 384}
    backbone = args["base_bev_backbone"]
    args["where2comm_fusion"] = {
        "fully": False, "voxel_size": list(args["voxel_size"]), "downsample_rate": 4, "in_channels": 256,
        "multi_scale": multi_scale, "layer_nums": list(backbone["layer_nums"]),
        "num_filters": list(backbone["num_filters"]),
        "communication": {"round": 1, "threshold": 0.01, "gaussian_smooth": {"k_size": 5, "c_sigma": 1.0}}}
    if revqom:
        args["compression"] = "revqom"
        args["revqom"] = {"codebook_size": 16, "num_stages": 2}
    return hypes


def tiny_cobevt_hypes(root: Path, revqom: bool = False) -> dict:
    """tiny_hypes('point_pillar_fcooper') turned into main's CoBEVT layout (32 x 32 fused map)."""
    hypes = tiny_hypes("point_pillar_fcooper", root)
    hypes["name"] = "point_pillar_cobevt_tiny"
    hypes["model"]["core_method"] = "point_pillar_cobevt"
    args = hypes["model"]["args"]
    args["shrink_header"] = {"kernal_size": [3], "stride": [2], "padding": [1], "dim": [256], "input_dim": 384}
    args["fax_fusion"] = {"input_dim": 256, "mlp_dim": 256, "agent_size": args["max_cav"], "window_size": 4,
                          "dim_head": 32, "drop_out": 0.1, "depth": 1, "mask": True}
    hypes["postprocess"]["anchor_args"]["feature_stride"] = 4
    if revqom:
        args["compression"] = "revqom"
        args["revqom"] = {"codebook_size": 16, "num_stages": 2}
    return hypes


def tiny_v2xvit_hypes(root: Path, **revqom) -> dict:
    """tiny_hypes('point_pillar_fcooper') turned into OpenCOOD main's V2X-ViT layout (small)."""
    hypes = copy.deepcopy(tiny_hypes("point_pillar_fcooper", root))
    hypes["name"] = "point_pillar_transformer_tiny"
    hypes["fusion"]["args"]["cur_ego_pose_flag"] = False
    hypes["postprocess"]["anchor_args"]["feature_stride"] = 4  # 128 pillars -> 32 x 32 features
    args = hypes["model"]["args"]
    hypes["model"]["core_method"] = "point_pillar_transformer"
    args["shrink_header"] = {"kernal_size": [3], "stride": [2], "padding": [1], "dim": [32], "input_dim": 384}
    encoder = v2xvit_encoder_args(dim=32, windows=(4, 8, 16))
    encoder["sttf"]["voxel_size"] = list(args["voxel_size"])
    args["transformer"] = {"encoder": encoder}
    if revqom:
        args["compression"] = "revqom"
        args["revqom"] = dict(revqom)
    return hypes


def v2xvit_encoder_args(dim: int = 16, windows: tuple[int, ...] = (2, 4), use_roi_mask: bool = True,
                 fusion_method: str = "split_attn") -> dict:
    """A small ``transformer.encoder`` block in OpenCOOD main's layout (no dropout)."""
    return {
        "num_blocks": 1, "depth": 1, "use_roi_mask": use_roi_mask, "use_RTE": True, "RTE_ratio": 2,
        "cav_att_config": {"dim": dim, "use_hetero": True, "use_RTE": True, "RTE_ratio": 2, "heads": 2,
                           "dim_head": 8, "dropout": 0.0},
        "pwindow_att_config": {"dim": dim, "heads": [2] * len(windows), "dim_head": [8] * len(windows),
                               "dropout": 0.0, "window_size": list(windows), "relative_pos_embedding": True,
                               "fusion_method": fusion_method},
        "feed_forward": {"mlp_dim": 2 * dim, "dropout": 0.0},
        "sttf": {"voxel_size": [0.4, 0.4, 4.0], "downsample_rate": 4},
    }
