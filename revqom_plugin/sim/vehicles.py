"""Vehicle shapes and traffic (metres, degrees, m/s).

Shapes: hatchbacks, sedans and SUVs (labelled boxes l 3.9-5.1, w 1.75-2.05,
h 1.4-1.75 m), vans and box trucks (the tall occluders). Each mesh is built in the box
frame (centre of the labelled box, x forward) and fills the box up to ``box_padding`` on
every side: lower body with bumpers, a narrower glass cabin, wheels.

Traffic: parked cars in street slots and parking lots (some lot cars at random yaw),
moving cars that follow lanes through the road grid and turn at intersections (quadratic
Bezier arcs), some standing in queues; connected vehicles (CAVs) are moving cars that
stay near the ego. Tracks never overlap (separating-axis test at every frame).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .geometry import (
    Mesh,
    MeshBuilder,
    box,
    hexahedron,
    obb_corners_2d,
    obb_overlap,
    pose_to_matrix,
    prism_xz,
    tilt_from_gradient,
)
from .presets import TrafficConfig
from .town import Road, Town

# labelled box sizes (l, w, h ranges) and shares among ordinary cars
CAR_KINDS = {
    "hatchback": ((3.9, 4.35), (1.75, 1.85), (1.42, 1.55), 0.27),
    "sedan": ((4.4, 5.0), (1.78, 1.92), (1.40, 1.50), 0.40),
    "suv": ((4.4, 5.1), (1.85, 2.05), (1.60, 1.75), 0.33),
}
TALL_KINDS = {
    "van": ((4.9, 5.9), (1.95, 2.10), (1.90, 2.50)),
    "truck": ((6.5, 8.5), (2.20, 2.50), (2.80, 3.40)),
}
GLASS, TYRE = 0.08, 0.05


@dataclass
class VehicleModel:
    """A vehicle's labelled box (full sizes) and its mesh in the box frame."""

    kind: str
    length: float
    width: float
    height: float
    mesh: Mesh


def _paint(rng: np.random.Generator) -> float:
    return float(rng.uniform(0.06, 0.2) if rng.random() < 0.35 else rng.uniform(0.3, 0.85))


def _wheels(mb: MeshBuilder, L: float, W: float, z0: float, r: float, axles: list[float]) -> None:
    for xa in axles:
        for side in (-1, 1):
            y_in, y_out = side * (W / 2 - 0.26), side * (W / 2 - 0.03)
            v, t = box((xa - r, min(y_in, y_out), z0), (xa + r, max(y_in, y_out), z0 + 2 * r))
            mb.add(v, t, TYRE)


def _cabin(mb: MeshBuilder, x_b: tuple[float, float], x_t: tuple[float, float], z_b: float, z_t: float,
           w_b: float, w_t: float, paint: float) -> None:
    c = np.array([[x_b[0], -w_b / 2, z_b], [x_b[1], -w_b / 2, z_b], [x_b[1], w_b / 2, z_b], [x_b[0], w_b / 2, z_b],
                  [x_t[0], -w_t / 2, z_t], [x_t[1], -w_t / 2, z_t], [x_t[1], w_t / 2, z_t], [x_t[0], w_t / 2, z_t]])
    v, t = hexahedron(c)
    refl = np.array([paint] * 2 + [paint] * 2 + [GLASS] * 8, np.float32)  # bottom, roof, windows
    mb.add(v, t, refl)


def build_vehicle_mesh(kind: str, L: float, W: float, H: float, rng: np.random.Generator) -> Mesh:
    """Mesh of a ``kind`` vehicle whose bounding box is exactly L x W x H (centred)."""
    mb = MeshBuilder()
    z0, top = -H / 2, H / 2
    paint = _paint(rng)
    if kind in CAR_KINDS:
        r = {"hatchback": 0.30, "sedan": 0.32, "suv": 0.36}[kind] * rng.uniform(0.95, 1.05)
        clear = {"hatchback": 0.16, "sedan": 0.15, "suv": 0.22}[kind]
        belt = z0 + {"hatchback": 0.62, "sedan": 0.63, "suv": 0.60}[kind] * H
        cab_b, cab_t = {"hatchback": ((-0.47, 0.20), (-0.43, 0.02)),
                        "sedan": ((-0.30, 0.22), (-0.19, 0.04)),
                        "suv": ((-0.48, 0.25), (-0.46, 0.07))}[kind]
        x_tail = -L / 2
        prof = np.array([
            [x_tail, z0 + clear + 0.14], [x_tail + 0.25, z0 + clear], [L / 2 - 0.3, z0 + clear],
            [L / 2, z0 + clear + 0.16], [L / 2, belt - 0.14], [L / 2 - 0.35, belt],
            [x_tail + 0.12, belt], [x_tail, belt - 0.08]])
        v, t = prism_xz(prof, -W / 2, W / 2)
        mb.add(v, t, paint)
        _cabin(mb, (cab_b[0] * L, cab_b[1] * L), (cab_t[0] * L, cab_t[1] * L), belt, top,
               W - 0.12, W - 0.36 - 0.1 * rng.random(), paint)
        wb = 0.30 * L
        _wheels(mb, L, W, z0, r, [wb + 0.02 * L, -wb])
    elif kind == "van":
        r, clear = 0.34, 0.2
        prof = np.array([[-L / 2, z0 + clear], [L / 2 - 0.1, z0 + clear], [L / 2, z0 + clear + 0.2],
                         [L / 2, z0 + 0.45 * H], [L / 2 - 0.9, top - 0.1], [L / 2 - 1.3, top],
                         [-L / 2, top]])
        v, t = prism_xz(prof, -W / 2, W / 2)
        refl = np.full(len(t), paint, np.float32)
        mb.add(v, t, refl)
        _wheels(mb, L, W, z0, r, [L / 2 - 0.9, -L / 2 + 0.9])
    elif kind == "truck":
        r, clear = 0.45, 0.35
        cab_l = 2.2
        # cab at the front, cargo box behind, chassis below
        v, t = hexahedron(np.array([
            [L / 2 - cab_l, -W / 2 + 0.05, z0 + clear], [L / 2, -W / 2 + 0.05, z0 + clear],
            [L / 2, W / 2 - 0.05, z0 + clear], [L / 2 - cab_l, W / 2 - 0.05, z0 + clear],
            [L / 2 - cab_l, -W / 2 + 0.1, z0 + 0.8 * H], [L / 2 - 0.3, -W / 2 + 0.1, z0 + 0.8 * H],
            [L / 2 - 0.3, W / 2 - 0.1, z0 + 0.8 * H], [L / 2 - cab_l, W / 2 - 0.1, z0 + 0.8 * H]]))
        mb.add(v, t, paint)
        v, t = box((-L / 2, -W / 2, z0 + 0.9), (L / 2 - cab_l - 0.15, W / 2, top))
        mb.add(v, t, float(rng.uniform(0.4, 0.8)))
        v, t = box((-L / 2 + 0.2, -0.5, z0 + clear), (L / 2 - 0.3, 0.5, z0 + 0.9))
        mb.add(v, t, 0.1)
        _wheels(mb, L, W, z0, r, [L / 2 - 1.2, -L / 2 + 2.2, -L / 2 + 1.1])
    else:
        raise ValueError(f"unknown vehicle kind {kind!r}")
    return mb.build()


def sample_model(rng: np.random.Generator, cfg: TrafficConfig, tall: bool = True) -> VehicleModel:
    """Draw a vehicle kind and size; ``tall=False`` keeps to ordinary cars (CAVs)."""
    u = rng.random()
    if tall and u < cfg.truck_share:
        kind = "truck"
    elif tall and u < cfg.truck_share + cfg.van_share:
        kind = "van"
    else:
        kinds = list(CAR_KINDS)
        kind = str(rng.choice(kinds, p=[CAR_KINDS[k][3] for k in kinds]))
    (l0, l1), (w0, w1), (h0, h1) = (CAR_KINDS[kind][:3] if kind in CAR_KINDS else TALL_KINDS[kind])
    L, W, H = (round(float(rng.uniform(a, b)), 3) for a, b in ((l0, l1), (w0, w1), (h0, h1)))
    pad = cfg.box_padding
    mesh = build_vehicle_mesh(kind, L - 2 * pad, W - 2 * pad, H - 2 * pad, rng)
    return VehicleModel(kind, L, W, H, mesh)


@dataclass
class Track:
    """A vehicle over the frames: footprint centre (x, y), heading, speed."""

    vid: int
    model: VehicleModel
    x: np.ndarray  # (T,)
    y: np.ndarray
    yaw: np.ndarray  # degrees
    speed: np.ndarray  # m/s
    role: str  # "cav", "moving" or "parked"

    def footprints(self, pad_l: float = 0.0, pad_w: float = 0.0) -> np.ndarray:
        return obb_corners_2d(self.x, self.y, self.yaw, self.model.length + pad_l, self.model.width + pad_w)

    def box_pose(self, t: int, town: Town) -> list[float]:
        """Pose of the labelled box centre, [x, y, z, roll, yaw, pitch], rounded (mm, 1e-4 deg).

        The vehicle lies on the ground's tangent plane; z is the ground height plus half the
        box height (OpenCOOD adds ``center = [0, 0, h/2]`` to ``location`` unrotated).
        """
        x, y, yaw = float(self.x[t]), float(self.y[t]), float(self.yaw[t])
        roll, pitch = tilt_from_gradient(town.ground.gradient(x, y), yaw)
        z = float(town.ground.height(x, y)) + self.model.height / 2
        yaw = (yaw + 180.0) % 360.0 - 180.0
        return [round(x, 4), round(y, 4), round(z, 4), round(roll, 4), round(yaw, 4), round(pitch, 4)]

    def world_mesh(self, t: int, town: Town) -> Mesh:
        return self.model.mesh.transformed(pose_to_matrix(self.box_pose(t, town)))


# ---------------------------------------------------------------------------------------
# lanes and paths


def _right(d: np.ndarray) -> np.ndarray:
    return np.array([d[1], -d[0]])


def _lane_point(road: Road, along: float, dsign: float, lane: int) -> np.ndarray:
    d = np.array([dsign, 0.0]) if road.axis == 0 else np.array([0.0, dsign])
    base = np.array([along, road.coord]) if road.axis == 0 else np.array([road.coord, along])
    return base + _right(d) * road.lane_offset(lane)


def _direction(road: Road, dsign: float) -> np.ndarray:
    return np.array([dsign, 0.0]) if road.axis == 0 else np.array([0.0, dsign])


def build_path(rng: np.random.Generator, town: Town, road: Road, dsign: float, lane: int, along: float,
               length: float, turn_prob: tuple[float, float]) -> np.ndarray:
    """Polyline (N, 2), about 1 m apart, from a lane position, turning at intersections."""
    pts = [_lane_point(road, along, dsign, lane)]
    travelled = 0.0
    while travelled < length + 10.0:
        d = _direction(road, dsign)
        crossings = [q for q in town.crossing_roads(road)
                     if (q.coord - along) * dsign > q.carriage_half + 1.5]
        if not crossings:  # straight on to the end of the world
            end = along + dsign * (length + 10.0 - travelled)
            seg = np.linspace(along, end, max(2, int(abs(end - along)) + 1))[1:]
            pts += [_lane_point(road, s, dsign, lane) for s in seg]
            break
        q = min(crossings, key=lambda r: (r.coord - along) * dsign)
        stop = q.coord - dsign * (q.carriage_half + 1.0)
        seg = np.linspace(along, stop, max(2, int(abs(stop - along)) + 1))[1:]
        pts += [_lane_point(road, s, dsign, lane) for s in seg]
        travelled += abs(stop - along)
        p_left, p_right = turn_prob
        u = rng.random()
        junction = np.array([q.coord, road.coord]) if road.axis == 0 else np.array([road.coord, q.coord])
        if u < p_left + p_right:
            d_new = -_right(d) if u < p_left else _right(d)
            dsign_new = float(d_new[q.axis])
            lane_new = min(lane, q.lanes - 1)
            a_pt = pts[-1]
            exit_along = (junction[q.axis]) + dsign_new * (road.carriage_half + 1.0)
            b_pt = _lane_point(q, exit_along, dsign_new, lane_new)
            ctrl = junction + _right(d) * road.lane_offset(lane) + _right(d_new) * q.lane_offset(lane_new)
            s = np.linspace(0, 1, 16)[1:, None]
            arc = (1 - s) ** 2 * a_pt + 2 * (1 - s) * s * ctrl + s ** 2 * b_pt
            pts += list(arc)
            travelled += float(np.sum(np.linalg.norm(np.diff(np.vstack([a_pt, arc]), axis=0), axis=1)))
            road, dsign, lane, along = q, dsign_new, lane_new, exit_along
        else:
            along = q.coord + dsign * (q.carriage_half + 1.0)
            pts.append(_lane_point(road, along, dsign, lane))
            travelled += 2 * (q.carriage_half + 1.0)
    return np.asarray(pts)


def _sample_path(path: np.ndarray, s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Positions and headings (degrees) at arc lengths ``s`` along a polyline."""
    seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
    keep = np.r_[True, seg > 1e-6]
    path = path[keep]
    cum = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(path, axis=0), axis=1))]
    x = np.interp(s, cum, path[:, 0])
    y = np.interp(s, cum, path[:, 1])
    xa = np.interp(s + 0.6, cum, path[:, 0]) - np.interp(s - 0.6, cum, path[:, 0])
    ya = np.interp(s + 0.6, cum, path[:, 1]) - np.interp(s - 0.6, cum, path[:, 1])
    return x, y, np.degrees(np.arctan2(ya, xa))


class TrafficBuilder:
    """Places CAVs, moving and parked vehicles without overlaps."""

    def __init__(self, rng: np.random.Generator, town: Town, cfg: TrafficConfig, frames: int, dt: float) -> None:
        self.rng, self.town, self.cfg, self.frames, self.dt = rng, town, cfg, frames, dt
        self.tracks: list[Track] = []
        self._prints: list[np.ndarray] = []  # padded footprints (T, 4, 2)
        self._extents = np.zeros((0, 4))  # x0, y0, x1, y1 of each footprint over all frames

    @staticmethod
    def _extent(fp: np.ndarray) -> np.ndarray:
        return np.r_[fp[..., 0].min(), fp[..., 1].min(), fp[..., 0].max(), fp[..., 1].max()]

    def _free(self, fp: np.ndarray) -> bool:
        e = self._extent(fp)
        ex = self._extents
        near = np.flatnonzero((ex[:, 0] <= e[2]) & (ex[:, 2] >= e[0]) & (ex[:, 1] <= e[3]) & (ex[:, 3] >= e[1]))
        return not any(np.any(obb_overlap(fp, self._prints[i])) for i in near)

    def _add(self, track: Track, pad_l: float = 0.8, pad_w: float = 0.4) -> None:
        self.tracks.append(track)
        fp = track.footprints(pad_l, pad_w)
        self._prints.append(fp)
        self._extents = np.vstack([self._extents, self._extent(fp)])

    def _moving_candidate(self, vid: int, role: str, model: VehicleModel, near: np.ndarray | None = None,
                          stopped: bool = False) -> Track | None:
        rng, town = self.rng, self.town
        weights = np.array([r.hi - r.lo for r in town.roads])
        road = town.roads[int(rng.choice(len(town.roads), p=weights / weights.sum()))]
        dsign = float(rng.choice([-1.0, 1.0]))
        lane = int(rng.integers(0, road.lanes))
        x0, y0, x1, y1 = town.bounds
        lo, hi = (x0, x1) if road.axis == 0 else (y0, y1)
        if near is not None:  # start within ~50 m of a point
            c = near[road.axis]
            if abs(near[1 - road.axis] - road.coord) > 55.0:
                return None
            lo, hi = max(lo, c - 50.0), min(hi, c + 50.0)
        along = float(rng.uniform(lo, hi))
        p = _lane_point(road, along, dsign, lane)
        if town.in_intersection(p[0], p[1], margin=3.0):
            return None
        t = np.arange(self.frames) * self.dt
        if stopped:
            speed = np.zeros(self.frames)
        else:
            v0 = rng.uniform(*self.cfg.speed)
            acc = rng.uniform(-0.8, 0.8)
            speed = np.maximum(0.0, v0 + acc * t)
        s = np.r_[0.0, np.cumsum((speed[:-1] + speed[1:]) / 2 * self.dt)]
        path = build_path(rng, town, road, dsign, lane, along, float(s[-1]) + 2.0, self.cfg.turn_prob)
        x, y, yaw = _sample_path(path, s)
        return Track(vid, model, x, y, yaw, speed, role)

    def add_cavs(self, n: int, first_id: int) -> list[Track]:
        """Ego (moving, near the town centre) and ``n - 1`` CAVs staying close to it."""
        rng = self.rng
        cavs: list[Track] = []
        for _ in range(5000):
            model = sample_model(rng, self.cfg, tall=False)
            near = np.zeros(2) if not cavs else np.array([cavs[0].x[0], cavs[0].y[0]])
            tr = self._moving_candidate(first_id + len(cavs), "cav", model, near=near)
            if tr is None or tr.speed.max() < 1.0 and not cavs:
                continue
            if cavs:
                dist = np.hypot(tr.x - cavs[0].x, tr.y - cavs[0].y)
                if dist.max() > self.cfg.cav_max_distance or dist.min() < 8.0:
                    continue
            fp = tr.footprints(0.8, 0.4)
            if not self._free(fp):
                continue
            self._add(tr)
            cavs.append(tr)
            if len(cavs) == n:
                break
        if len(cavs) < 2 and n >= 2:  # pragma: no cover - towns are large enough
            raise RuntimeError("could not place the connected vehicles")
        return cavs

    def add_moving(self, n: int, first_id: int) -> int:
        placed = 0
        for _ in range(n * 30):
            if placed == n:
                break
            model = sample_model(self.rng, self.cfg)
            tr = self._moving_candidate(first_id + placed, "moving", model,
                                        stopped=self.rng.random() < self.cfg.stopped_share)
            if tr is None or not self._free(tr.footprints(0.8, 0.4)):
                continue
            self._add(tr)
            placed += 1
        return placed

    def add_parked(self, first_id: int) -> int:
        """Fill street and lot slots (occupancy drawn per town); some lot cars at random yaw."""
        rng, cfg = self.rng, self.cfg
        street = rng.uniform(*cfg.street_parking)
        lot = rng.uniform(*cfg.lot_parking)
        vid = first_id
        T = self.frames
        for slot in self.town.slots:
            if rng.random() >= (street if slot.kind == "street" else lot):
                continue
            for _ in range(3):
                model = sample_model(rng, cfg, tall=slot.kind == "street")
                if model.length <= slot.length - 0.3 and model.width <= slot.width + 0.3:
                    break
            else:
                continue
            if slot.kind == "lot" and rng.random() < cfg.lot_random_yaw_share:
                yaw = float(rng.uniform(-180, 180))
            else:
                yaw = slot.yaw + (180.0 if rng.random() < (0.05 if slot.kind == "street" else 0.4) else 0.0)
                yaw += float(rng.normal(0.0, 2.0 if slot.kind == "street" else 5.0))
            c, s = np.cos(np.radians(slot.yaw)), np.sin(np.radians(slot.yaw))
            jitter_l = rng.uniform(-1, 1) * max(0.0, (slot.length - model.length) / 2 - 0.1)
            jitter_w = rng.uniform(-0.12, 0.12)
            x = slot.x + c * jitter_l - s * jitter_w
            y = slot.y + s * jitter_l + c * jitter_w
            tr = Track(vid, model, np.full(T, x), np.full(T, y), np.full(T, yaw), np.zeros(T), "parked")
            if not self._free(tr.footprints(0.1, 0.1)):
                continue
            self._add(tr, 0.1, 0.1)
            vid += 1
        return vid - first_id
