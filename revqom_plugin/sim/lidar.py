"""Spinning LiDAR: beam pattern, ray casting with open3d's RaycastingScene, noise.

Two scenes: a static one built once per scenario (ground, structures, distractors and
one mesh per parked vehicle) and a dynamic one rebuilt per timestep (one mesh per moving
vehicle). A ray's return is the nearer of the two hits; its geometry id names the object,
so every point carries the global id of the vehicle it hit (free labels).

Returns: range noise (Gaussian, along the ray), dropout growing with range squared and
for weak returns, intensity = reflectivity x (0.3 + 0.7 |cos incidence|) x
exp(-atmosphere x range) + noise, clipped to [0, 1]. Points are written in the sensor
frame of ``lidar_pose`` (OpenCOOD's ``x_to_world`` convention).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import require

from .geometry import Mesh, pose_to_matrix
from .presets import LidarConfig
from .town import Town

INVALID = np.iinfo(np.uint32).max
# kinds of geometry
GROUND, STRUCTURE, DISTRACTOR, VEHICLE = 0, 1, 2, 3
#: object id written for points that hit anything but a vehicle
BACKGROUND_ID = -1


def beam_directions(channels: int, fov_down: float, fov_up: float, azimuth_steps: int,
                    phase: float = 0.0) -> np.ndarray:
    """Unit ray directions (channels * azimuth_steps, 3) in the sensor frame, ring-major.

    Elevations are evenly spaced from ``fov_down`` to ``fov_up`` (degrees); azimuths start
    at ``phase`` (degrees) and go round once.
    """
    el = np.radians(np.linspace(fov_down, fov_up, channels))
    az = np.radians(phase + np.arange(azimuth_steps) * 360.0 / azimuth_steps)
    e, a = np.meshgrid(el, az, indexing="ij")
    return np.stack([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)], -1).reshape(-1, 3)


def _o3d():
    return require("open3d")


class _Scene:
    """A RaycastingScene with a table: geometry id -> (kind, object id, reflectivities)."""

    def __init__(self) -> None:
        o3d = _o3d()
        self.scene = o3d.t.geometry.RaycastingScene()
        self.kind: list[int] = []
        self.object_id: list[int] = []
        self._refl: list[np.ndarray] = []
        self._offset: np.ndarray | None = None
        self._table: np.ndarray | None = None

    def add(self, mesh: Mesh, kind: int, object_id: int = BACKGROUND_ID) -> None:
        if mesh.num_triangles == 0:
            return
        o3d = _o3d()
        gid = self.scene.add_triangles(o3d.core.Tensor(mesh.vertices.astype(np.float32)),
                                       o3d.core.Tensor(mesh.triangles.astype(np.uint32)))
        assert gid == len(self.kind)
        self.kind.append(kind)
        self.object_id.append(object_id)
        self._refl.append(mesh.reflectivity.astype(np.float32))

    def finish(self) -> None:
        self._offset = np.cumsum([0] + [len(r) for r in self._refl])[:-1].astype(np.int64)
        self._table = np.concatenate(self._refl) if self._refl else np.zeros(0, np.float32)
        self._kind = np.asarray(self.kind, np.int64)
        self._oid = np.asarray(self.object_id, np.int64)

    def cast(self, rays: np.ndarray) -> dict[str, np.ndarray]:
        o3d = _o3d()
        if not self.kind:
            n = len(rays)
            return {"t": np.full(n, np.inf, np.float32), "gid": np.full(n, INVALID, np.uint32),
                    "prim": np.zeros(n, np.uint32), "normal": np.zeros((n, 3), np.float32)}
        ans = self.scene.cast_rays(o3d.core.Tensor(rays))
        return {"t": ans["t_hit"].numpy(), "gid": ans["geometry_ids"].numpy(),
                "prim": ans["primitive_ids"].numpy(), "normal": ans["primitive_normals"].numpy()}

    def lookup(self, gid: np.ndarray, prim: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """kind, object id and reflectivity of hits (gid must be valid)."""
        g = gid.astype(np.int64)
        return self._kind[g], self._oid[g], self._table[self._offset[g] + prim.astype(np.int64)]


class World:
    """The static scene of a scenario plus the moving vehicles of the current timestep."""

    def __init__(self, town: Town, parked: list[tuple[int, Mesh]]) -> None:
        self.town = town
        self.static = _Scene()
        self.static.add(town.ground_mesh, GROUND)
        self.static.add(town.structure_mesh, STRUCTURE)
        self.static.add(town.distractor_mesh, DISTRACTOR)
        for vid, mesh in parked:
            self.static.add(mesh, VEHICLE, vid)
        self.static.finish()
        self.dynamic = _Scene()
        self.dynamic.finish()

    def set_moving(self, moving: list[tuple[int, Mesh]]) -> None:
        """Replace the dynamic scene (call once per timestep)."""
        self.dynamic = _Scene()
        for vid, mesh in moving:
            self.dynamic.add(mesh, VEHICLE, vid)
        self.dynamic.finish()

    def cast(self, origin: np.ndarray, dirs: np.ndarray) -> dict[str, np.ndarray]:
        """Nearest hit per ray: t (inf: none), kind, object id, reflectivity, normal."""
        rays = np.concatenate([np.broadcast_to(origin, dirs.shape), dirs], 1).astype(np.float32)
        a, b = self.static.cast(rays), self.dynamic.cast(rays)
        use_b = b["t"] < a["t"]
        t = np.where(use_b, b["t"], a["t"]).astype(np.float64)
        n = len(rays)
        kind = np.full(n, -1, np.int64)
        oid = np.full(n, BACKGROUND_ID, np.int64)
        refl = np.zeros(n, np.float32)
        normal = np.where(use_b[:, None], b["normal"], a["normal"])
        for scene, mask in ((self.static, ~use_b & (a["gid"] != INVALID)), (self.dynamic, use_b)):
            src = b if scene is self.dynamic else a
            if np.any(mask):
                k, o, r = scene.lookup(src["gid"][mask], src["prim"][mask])
                kind[mask], oid[mask], refl[mask] = k, o, r
        ground = kind == GROUND
        if np.any(ground):
            p = origin[None, :2] + dirs[ground, :2] * t[ground, None]
            refl[ground] = self.town.ground_reflectivity(p[:, 0], p[:, 1])
        return {"t": t, "kind": kind, "object_id": oid, "refl": refl, "normal": normal}


@dataclass
class Scan:
    """One sweep: points (N, 4) = sensor-frame xyz + intensity, and per-point object ids."""

    points: np.ndarray  # float32
    object_ids: np.ndarray  # int64, BACKGROUND_ID for non-vehicles


def scan(world: World, lidar_pose: list[float], cfg: LidarConfig, rng: np.random.Generator,
         self_id: int | None = None, fov_down: float | None = None) -> Scan:
    """Cast one full sweep from ``lidar_pose`` ([x, y, z, roll, yaw, pitch], m / deg).

    Returns hitting the agent's own vehicle (``self_id``) are dropped, as OpenCOOD would
    mask them. The azimuth phase of the sweep is random per call.
    """
    phase = float(rng.uniform(0.0, 360.0 / cfg.azimuth_steps))
    local = beam_directions(cfg.channels, cfg.fov_down if fov_down is None else fov_down, cfg.fov_up,
                            cfg.azimuth_steps, phase)
    m = pose_to_matrix(lidar_pose)
    dirs = local @ m[:3, :3].T
    hit = world.cast(m[:3, 3], dirs)
    t = hit["t"]
    keep = np.isfinite(t) & (t >= cfg.min_range) & (t <= cfg.max_range)
    if self_id is not None:
        keep &= hit["object_id"] != self_id
    n = len(t)
    cos_inc = np.abs(np.sum(hit["normal"] * dirs, 1))
    intensity = hit["refl"] * (0.3 + 0.7 * cos_inc) * np.exp(-cfg.atmosphere * np.where(keep, t, 0.0))
    intensity = np.clip(intensity + rng.normal(0.0, cfg.intensity_noise, n), 0.0, 1.0)
    t_noisy = t + rng.normal(0.0, cfg.range_noise, n)
    r = np.where(keep, t, 0.0) / cfg.max_range
    p_drop = cfg.dropout_base + cfg.dropout_far * r ** 2 \
        + cfg.dropout_weak * np.clip(1.0 - intensity / cfg.weak_intensity, 0.0, 1.0)
    keep &= rng.random(n) >= p_drop
    pts = local[keep] * t_noisy[keep, None]
    points = np.concatenate([pts, intensity[keep, None]], 1).astype(np.float32)
    return Scan(points, hit["object_id"][keep].astype(np.int64))
