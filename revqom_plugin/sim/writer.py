"""Scenario generation and the OPV2V file layout.

Layout (what OpenCOOD's ``BaseDataset`` reads)::

    root/<split>/<scenario>/<agent id>/<6-digit timestamp>.pcd    binary PCD, sensor frame,
                                                                  intensity in colors[:, 0]
    root/<split>/<scenario>/<agent id>/<6-digit timestamp>.yaml
    root/<split>/<scenario>/<agent id>/<6-digit timestamp>_object_ids.npy   (ours, int16)

Ids (global within a scenario, all four digits so that string order = numeric order):
ego CAV 1000, other CAVs 1001-1003, moving vehicles 2000+, parked vehicles 4000+, the
RSU 9000. OpenCOOD takes the first of the string-sorted agent folders as the ego, so
the ego is the CAV 1000 and the RSU comes last. With ``rsu_negative_id`` the RSU folder
is ``-1`` as in V2XSet: OpenCOOD main moves a negative first folder to the end, but
opencoodx 0.1.19 does not, so there ``-1`` (sorting before every digit) becomes the ego.

Yaml per agent and timestamp: ``lidar_pose`` [x, y, z, roll, yaw, pitch] (m, deg) of the
sensor; ``true_ego_pos`` / ``predicted_ego_pos`` (the vehicle's base pose, or the foot of
the RSU pole); ``ego_speed`` (km/h); ``RSU`` (bool); ``agent_type`` (``cav`` / ``rsu``);
``vehicles``: every labelled vehicle but the agent itself, as
``{id: {location (box bottom centre), center [0, 0, h/2], angle [roll, yaw, pitch],
extent (half sizes), speed (km/h), type, num_lidar_hits, num_lidar_hits_per_agent}}``.
Labels follow OPV2V: vehicles within ``label_radius`` (120 m) of the agent with at least
one point in the scan of some agent at this timestamp. ``num_lidar_hits`` counts this
scan's points on the vehicle, ``num_lidar_hits_per_agent`` maps every agent id to its
count (the same in all agents' files). OpenCOOD reads only ``location``, ``center``,
``angle`` and ``extent`` of a vehicle, so the extra keys are ignored.

The scene and sensor steps (:func:`build_scenario`, :func:`static_world`,
:func:`moving_meshes`, :func:`simulate_frame`, :func:`write_thinned`) are shared with
the DAIR-V2X-C layout of :mod:`revqom_plugin.sim.dair`.
"""

from __future__ import annotations

import json
import re
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from ..errors import require

from .geometry import pose_to_matrix
from .lidar import World, scan
from .presets import SimConfig, SplitConfig
from .stats import OPV2V_RANGE, frame_visibility
from .town import Town, build_town
from .vehicles import Track, TrafficBuilder

EGO_ID, MOVING_ID, PARKED_ID, RSU_ID = 1000, 2000, 4000, 9000
#: ranges (ego LiDAR frame) of the visibility statistics in data_protocol.yaml
VISIBILITY_RANGES = {"opv2v_range": OPV2V_RANGE, "square_51m": (-51.2, -51.2, -3.0, 51.2, 51.2, 1.0)}


@dataclass
class Agent:
    """A CAV (its track) or the RSU (fixed sensor pose)."""

    aid: int
    kind: str  # "cav" or "rsu"
    track: Track | None = None
    rsu_pose: list[float] | None = None  # sensor pose
    rsu_base: list[float] | None = None  # foot of the pole

    @property
    def folder(self) -> str:
        return str(self.aid)


@dataclass
class Scenario:
    town: Town
    tracks: list[Track]
    agents: list[Agent]
    frames: int
    info: dict[str, Any] = field(default_factory=dict)


def scenario_seed(split: SplitConfig, index: int) -> np.random.SeedSequence:
    return np.random.SeedSequence([split.seed, index, zlib.crc32(split.name.encode())])


def sensor_rng(split: SplitConfig, index: int) -> np.random.Generator:
    """The sensor stream of a scenario (scan phases, noise, dropout)."""
    return np.random.default_rng(scenario_seed(split, index).spawn(3)[2])


def build_scenario(cfg: SimConfig, split: SplitConfig, index: int) -> tuple[Scenario, np.random.Generator]:
    """Town, traffic and agents of one scenario; also returns the rng for the sensors."""
    town_ss, traffic_ss, sensor_ss = scenario_seed(split, index).spawn(3)
    town = build_town(np.random.default_rng(town_ss), cfg.town)
    rng = np.random.default_rng(traffic_ss)
    tb = TrafficBuilder(rng, town, cfg.traffic, split.frames, cfg.frame_dt)
    n_cav = int(rng.integers(cfg.traffic.cavs[0], cfg.traffic.cavs[1] + 1))
    cavs = tb.add_cavs(n_cav, EGO_ID)
    n_moving = tb.add_moving(int(rng.integers(cfg.traffic.moving[0], cfg.traffic.moving[1] + 1)), MOVING_ID)
    n_parked = tb.add_parked(PARKED_ID)
    assert PARKED_ID + n_parked < RSU_ID, "too many vehicles for the 4-digit id scheme"
    agents = [Agent(c.vid, "cav", track=c) for c in cavs]
    if cfg.traffic.rsu:
        agents.append(_place_rsu(rng, cfg, town, cavs[0]))
    info = {"cavs": len(cavs), "moving": n_moving, "parked": n_parked,
            "distractors": town.num_distractors, "rsu": bool(cfg.traffic.rsu)}
    return Scenario(town, tb.tracks, agents, split.frames, info), np.random.default_rng(sensor_ss)


def _place_rsu(rng: np.random.Generator, cfg: SimConfig, town: Town, ego: Track) -> Agent:
    """RSU on a pole at a corner of the intersection nearest the ego's middle position."""
    mid = len(ego.x) // 2
    p = np.array([ego.x[mid], ego.y[mid]])
    xs = [r for r in town.roads if r.axis == 1]
    ys = [r for r in town.roads if r.axis == 0]
    junctions = sorted(((rx, ry) for rx in xs for ry in ys),
                       key=lambda j: np.hypot(j[0].coord - p[0], j[1].coord - p[1]))
    chosen = None
    for rx, ry in junctions[:4]:
        sx, sy = rng.choice([-1.0, 1.0], 2)
        x = rx.coord + sx * (rx.carriage_half + 1.2)
        y = ry.coord + sy * (ry.carriage_half + 1.2)
        if np.hypot(ego.x - x, ego.y - y).max() <= cfg.traffic.cav_max_distance:
            chosen = (x, y, rx, ry)
            break
    if chosen is None:
        rx, ry = junctions[0]
        chosen = (rx.coord + rx.carriage_half + 1.2, ry.coord + ry.carriage_half + 1.2, rx, ry)
    x, y, rx, ry = chosen
    yaw = float(np.degrees(np.arctan2(ry.coord - y, rx.coord - x)))
    height = float(rng.uniform(*cfg.lidar.rsu_height))
    ground = float(town.ground.height(x, y))
    aid = -1 if cfg.rsu_negative_id else RSU_ID
    base = [round(x, 4), round(y, 4), round(ground, 4), 0.0, round(yaw, 4), 0.0]
    pose = [base[0], base[1], round(ground + height, 4), 0.0, base[4], 0.0]
    return Agent(aid, "rsu", rsu_pose=pose, rsu_base=base)


def sensor_pose(agent: Agent, t: int, town: Town, mount_above_roof: float) -> list[float]:
    """Sensor pose [x, y, z, roll, yaw, pitch]: above the roof centre, tilted with the car."""
    if agent.kind == "rsu":
        return list(agent.rsu_pose)
    tr = agent.track
    pose = tr.box_pose(t, town)
    m = pose_to_matrix(pose)
    pos = m[:3, 3] + m[:3, 2] * (tr.model.height / 2 + mount_above_roof)
    return [round(float(pos[0]), 4), round(float(pos[1]), 4), round(float(pos[2]), 4), *pose[3:]]


def _vehicle_entry(tr: Track, t: int, town: Town) -> dict[str, Any]:
    pose = tr.box_pose(t, town)
    h2 = round(tr.model.height / 2, 4)
    return {
        "location": [pose[0], pose[1], round(pose[2] - h2, 4)],
        "center": [0.0, 0.0, h2],
        "angle": [pose[3], pose[4], pose[5]],
        "extent": [round(tr.model.length / 2, 4), round(tr.model.width / 2, 4), h2],
        "speed": round(float(tr.speed[t]) * 3.6, 3),
        "type": tr.model.kind,
    }


_PLAIN = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")
_RESERVED = {"y", "n", "yes", "no", "on", "off", "true", "false", "null"}


def _scalar(v: Any) -> str:
    if isinstance(v, (bool, np.bool_)):
        return "true" if v else "false"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        v = float(v)
        if v != v:
            return ".nan"
        if v in (float("inf"), float("-inf")):
            return ".inf" if v > 0 else "-.inf"
        text = repr(v)
        if "e" in text and "." not in text.split("e")[0]:  # YAML 1.1 floats need a dot
            mant, exp = text.split("e")
            text = f"{mant}.0e{exp}"
        return text
    if isinstance(v, str):
        return v if _PLAIN.match(v) and v.lower() not in _RESERVED else json.dumps(v)
    if v is None:
        return "null"
    raise TypeError(f"cannot write {type(v).__name__} to yaml")


def to_yaml(obj: dict[str, Any], depth: int = 0) -> str:
    """Deterministic, fast YAML for our scan files (block mappings, flow lists and leaf maps).

    ``yaml.safe_load`` and OpenCOOD's ``load_yaml`` read it back to ``obj`` exactly.
    """
    lines = []
    pad = "  " * depth
    for key in sorted(obj, key=lambda k: (isinstance(k, str), k)):
        v = obj[key]
        k = _scalar(key)
        if isinstance(v, dict):
            if not v:
                lines.append(f"{pad}{k}: {{}}\n")
            elif depth >= 2 and not any(isinstance(x, (dict, list, tuple)) for x in v.values()):
                items = ", ".join(f"{_scalar(a)}: {_scalar(b)}" for a, b in sorted(v.items()))
                lines.append(f"{pad}{k}: {{{items}}}\n")
            else:
                lines.append(f"{pad}{k}:\n" + to_yaml(v, depth + 1))
        elif isinstance(v, (list, tuple)):
            lines.append(f"{pad}{k}: [{', '.join(_scalar(x) for x in v)}]\n")
        else:
            lines.append(f"{pad}{k}: {_scalar(v)}\n")
    return "".join(lines)


def _write_pcd(path: Path, points: np.ndarray) -> None:
    o3d = require("open3d")

    pcd = o3d.geometry.PointCloud()
    pcd.points = o3d.utility.Vector3dVector(points[:, :3].astype(np.float64))
    pcd.colors = o3d.utility.Vector3dVector(np.repeat(points[:, 3:4], 3, 1).astype(np.float64))
    if len(points) == 0:  # open3d refuses to write an empty cloud: write the header ourselves
        path.write_bytes(b"# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\nFIELDS x y z rgb\n"
                         b"SIZE 4 4 4 4\nTYPE F F F F\nCOUNT 1 1 1 1\nWIDTH 0\nHEIGHT 1\n"
                         b"VIEWPOINT 0 0 0 1 0 0 0\nPOINTS 0\nDATA binary\n")
        return
    if not o3d.io.write_point_cloud(str(path), pcd, write_ascii=False, compressed=False, print_progress=False):
        raise OSError(f"open3d could not write {path}")


def timestamp_name(cfg: SimConfig, t: int) -> str:
    return f"{cfg.timestamp_start + cfg.timestamp_step * t:06d}"


def simulate_frame(cfg: SimConfig, sc: Scenario, world: World, t: int, rng: np.random.Generator,
           by_id: dict[int, Track]) -> tuple[dict[str, dict[str, Any]], dict[str, Any]]:
    """Scan every agent of ``sc.agents`` at frame ``t`` (``world`` holds the moving vehicles
    of ``t``; ``rng`` is the scenario's sensor stream); returns the OPV2V yaml params and
    the scans, per agent folder. Shared by every layout."""
    town = sc.town
    poses = {a.aid: sensor_pose(a, t, town, cfg.lidar.mount_above_roof) for a in sc.agents}
    scans = {}
    for a in sc.agents:
        scans[a.aid] = scan(world, poses[a.aid], cfg.lidar, rng,
                            self_id=a.aid if a.kind == "cav" else None,
                            fov_down=cfg.lidar.rsu_fov_down if a.kind == "rsu" else None)
    hits: dict[int, dict[int, int]] = {}  # vehicle -> agent -> points
    for aid, sc_ in scans.items():
        ids, counts = np.unique(sc_.object_ids[sc_.object_ids >= 0], return_counts=True)
        for vid, n in zip(ids.tolist(), counts.tolist(), strict=True):
            hits.setdefault(int(vid), {})[aid] = int(n)
    params_by_folder, scans_by_folder = {}, {}
    for a in sc.agents:
        pose = poses[a.aid]
        vehicles = {}
        for vid in sorted(hits):
            if vid == a.aid:
                continue
            tr = by_id[vid]
            if np.hypot(tr.x[t] - pose[0], tr.y[t] - pose[1]) > cfg.label_radius:
                continue
            entry = _vehicle_entry(tr, t, town)
            per_agent = {int(b.aid): int(hits[vid].get(b.aid, 0)) for b in sc.agents}
            entry["num_lidar_hits"] = per_agent[a.aid]
            entry["num_lidar_hits_per_agent"] = per_agent
            vehicles[int(vid)] = entry
        if a.kind == "cav":
            tr = a.track
            bp = tr.box_pose(t, town)
            ego_pos = [bp[0], bp[1], round(bp[2] - tr.model.height / 2, 4), *bp[3:]]
            speed = round(float(tr.speed[t]) * 3.6, 3)
        else:
            ego_pos, speed = list(a.rsu_base), 0.0
        params_by_folder[a.folder] = {
            "RSU": a.kind == "rsu",
            "agent_type": a.kind,
            "ego_speed": speed,
            "lidar_pose": [float(v) for v in pose],
            "predicted_ego_pos": [float(v) for v in ego_pos],
            "true_ego_pos": [float(v) for v in ego_pos],
            "vehicles": vehicles,
        }
        scans_by_folder[a.folder] = scans[a.aid]
    return params_by_folder, scans_by_folder


def _thin(sc: Scenario, rows: list[dict[str, Any]], excess: int, rng: np.random.Generator) -> int:
    """Remove ``excess`` parked vehicles among the ground truth ``rows``; returns how many."""
    parked = {tr.vid for tr in sc.tracks if tr.role == "parked"}
    cand = sorted(r["id"] for r in rows if r["id"] in parked)
    drop = set(rng.choice(cand, size=min(len(cand), excess), replace=False).tolist()) if cand else set()
    sc.tracks = [tr for tr in sc.tracks if tr.vid not in drop]
    return len(drop)


def generate_scenario(cfg: SimConfig, split: SplitConfig, index: int, split_dir: Path,
                      on_frame: Callable[[], None] | None = None) -> dict[str, Any]:
    """Simulate and write one scenario; returns a small summary.

    OpenCOOD pads ground truth to ``postprocess.max_num`` (100) boxes: scenarios whose
    frames would exceed ``cfg.max_gt_per_frame`` boxes in the OPV2V range lose parked
    vehicles (random, among those in the fullest frame's ground truth) and are rewritten
    until they fit (:func:`write_thinned`).
    """
    sc, _ = build_scenario(cfg, split, index)
    out = Path(split_dir) / f"scenario_{index:03d}"
    return write_thinned(cfg, sc, split, index,
                         lambda s, cb: _write_scenario(cfg, s, out, cb, split, index), on_frame, "opv2v_range")


def write_thinned(cfg: SimConfig, sc: Scenario, split: SplitConfig, index: int,
                  write: Callable[[Scenario, Callable[[], None] | None], dict[str, Any]],
                  on_frame: Callable[[], None] | None, gt_key: str) -> dict[str, Any]:
    """Run ``write(sc, on_frame)`` (which returns a summary with ``visibility[gt_key]`` and
    ``_worst``, the ground-truth rows of the fullest frame) and, while some frame has more
    than ``cfg.max_gt_per_frame`` boxes, remove parked vehicles and write again (at most
    20 times, the same files overwritten). Shared by every layout."""
    thin_rng = np.random.default_rng(scenario_seed(split, index).spawn(4)[3])
    thinned = 0
    for attempt in range(20):
        summary = write(sc, on_frame if attempt == 0 else None)
        if summary["visibility"][gt_key]["max_gt"] <= cfg.max_gt_per_frame:
            break
        n = _thin(sc, summary.pop("_worst"), summary["visibility"][gt_key]["max_gt"]
                  - cfg.max_gt_per_frame + 3, thin_rng)
        if n == 0:  # nothing parked left to remove: keep it as it is
            break
        thinned += n
    summary.pop("_worst", None)
    summary["thinned_parked"] = thinned
    summary["parked"] = sum(tr.role == "parked" for tr in sc.tracks)
    return summary


def new_tally(keys: Any) -> dict[str, dict[str, int]]:
    """Empty visibility counters for the ranges ``keys`` (see :func:`add_to_tally`)."""
    return {key: {"gt": 0, "ego_below": 0, "fused_below": 0, "recovered": 0, "frames": 0, "max_gt": 0}
            for key in keys}


def add_to_tally(tally: dict[str, dict[str, int]], key: str, rows: list[dict[str, Any]]) -> bool:
    """Add one frame's ground-truth rows (:func:`stats.frame_visibility`); True when this
    frame has more boxes than every earlier one."""
    v = tally[key]
    v["gt"] += len(rows)
    v["ego_below"] += sum(r["ego"] < 5 for r in rows)
    v["fused_below"] += sum(r["fused"] < 5 for r in rows)
    v["recovered"] += sum(r["ego"] < 5 <= r["fused"] for r in rows)
    v["frames"] += 1
    fuller = len(rows) > v["max_gt"]
    v["max_gt"] = max(v["max_gt"], len(rows))
    return fuller


def static_world(sc: Scenario) -> World:
    """The scenario's static scene (town and parked vehicles); see :func:`moving_meshes`."""
    return World(sc.town, [(tr.vid, tr.world_mesh(0, sc.town)) for tr in sc.tracks if tr.role == "parked"])


def moving_meshes(sc: Scenario, t: int) -> list[tuple[int, Any]]:
    """(id, world mesh) of every non-parked vehicle at frame ``t``, for ``World.set_moving``."""
    return [(tr.vid, tr.world_mesh(t, sc.town)) for tr in sc.tracks if tr.role != "parked"]


def _write_scenario(cfg: SimConfig, sc: Scenario, out: Path, on_frame: Callable[[], None] | None,
                    split: SplitConfig, index: int) -> dict[str, Any]:
    if out.exists():
        import shutil

        shutil.rmtree(out)
    for a in sc.agents:
        (out / a.folder).mkdir(parents=True, exist_ok=True)
    world = static_world(sc)
    by_id = {tr.vid: tr for tr in sc.tracks}
    rng = sensor_rng(split, index)
    points_total = 0
    vis = new_tally(VISIBILITY_RANGES)
    ego_folder = sc.agents[0].folder
    worst: list[dict[str, Any]] = []
    for t in range(sc.frames):
        world.set_moving(moving_meshes(sc, t))
        params_by_folder, scans = simulate_frame(cfg, sc, world, t, rng, by_id)
        stamp = timestamp_name(cfg, t)
        for folder, params in params_by_folder.items():
            with open(out / folder / f"{stamp}.yaml", "w", encoding="utf-8") as f:
                f.write(to_yaml(params))
            s = scans[folder]
            _write_pcd(out / folder / f"{stamp}.pcd", s.points)
            if cfg.write_object_ids:
                np.save(out / folder / f"{stamp}_object_ids.npy", s.object_ids.astype(np.int16))
            points_total += len(s.points)
        for key, lidar_range in VISIBILITY_RANGES.items():
            rows = frame_visibility(params_by_folder, lidar_range, ego=ego_folder)
            if add_to_tally(vis, key, rows) and key == "opv2v_range":
                worst = rows
        if on_frame is not None:
            on_frame()
    return {"scenario": out.name, "frames": sc.frames, "agents": [a.aid for a in sc.agents],
            "points_per_scan": round(points_total / max(1, sc.frames * len(sc.agents)), 1), **sc.info,
            "visibility": vis, "_worst": worst}
