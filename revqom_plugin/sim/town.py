"""Town layout and static geometry (metres, degrees).

A town is a grid of roads (one or two lanes per direction, optional parking lanes,
sidewalks) between blocks, plus an outer ring of blocks. A block holds buildings along
its edges (with alleys, low walls and fences in the gaps), a parking lot (rows of
perpendicular slots), or a park (bushes, trees, kiosks). Sidewalks carry lamp poles and
trees. Car-sized unlabelled distractors (containers, crates, dumpsters, trailers, bushes)
stand in parking slots, lots and parks. The ground is a gentle heightfield (a few long
sine waves, grade <= ~2 %), with per-point reflectivity for asphalt, lane markings,
sidewalks and grass.

World frame: x, y horizontal, z up, the town centred near the origin. Roads with
``axis == 0`` run along x (at ``y = coord``), roads with ``axis == 1`` along y.
Traffic drives on the right of the road: for travel direction d, "right" is (d_y, -d_x).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .geometry import Mesh, MeshBuilder, blob, box, cylinder, oriented_box
from .presets import TownConfig

# reflectivities (0..1)
ASPHALT, MARKING, SIDEWALK, GRASS, LOT = 0.12, 0.55, 0.30, 0.20, 0.15


@dataclass
class Road:
    """A straight road; ``lanes`` per direction."""

    axis: int  # 0: along x at y = coord; 1: along y at x = coord
    coord: float
    lanes: int
    parking: bool
    sidewalk: float
    lo: float  # extent along its axis
    hi: float
    lane_width: float = 3.5
    parking_width: float = 2.4

    @property
    def carriage_half(self) -> float:
        """Half width of the driving lanes plus parking lanes."""
        return self.lanes * self.lane_width + (self.parking_width if self.parking else 0.0)

    @property
    def half_width(self) -> float:
        """Half width including the sidewalks."""
        return self.carriage_half + self.sidewalk

    def lane_offset(self, lane: int) -> float:
        """Distance of lane ``lane`` (0: next to the centre line) from the centre line."""
        return (lane + 0.5) * self.lane_width

    def parking_offset(self) -> float:
        return self.lanes * self.lane_width + self.parking_width / 2


@dataclass
class Slot:
    """A parking place (footprint centre, heading, size)."""

    x: float
    y: float
    yaw: float
    length: float
    width: float
    kind: str  # "street" or "lot"


@dataclass
class GroundField:
    """Heightfield z = sum_k a_k sin(k_k . (x, y) + phi_k)."""

    amp: np.ndarray
    wave: np.ndarray  # (K, 2) wave vectors, rad/m
    phase: np.ndarray

    def height(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        x, y = np.asarray(x, float), np.asarray(y, float)
        arg = x[..., None] * self.wave[:, 0] + y[..., None] * self.wave[:, 1] + self.phase
        return np.sum(self.amp * np.sin(arg), -1)

    def gradient(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        x, y = np.asarray(x, float), np.asarray(y, float)
        arg = x[..., None] * self.wave[:, 0] + y[..., None] * self.wave[:, 1] + self.phase
        c = self.amp * np.cos(arg)
        return np.stack([np.sum(c * self.wave[:, 0], -1), np.sum(c * self.wave[:, 1], -1)], -1)


@dataclass
class Town:
    """Layout, static meshes (world frame) and free parking slots of one town."""

    roads: list[Road]
    bounds: tuple[float, float, float, float]  # x0, y0, x1, y1 of the blocks
    ground: GroundField
    ground_mesh: Mesh
    structure_mesh: Mesh  # buildings, walls, fences, poles, trees
    distractor_mesh: Mesh  # car-sized unlabelled objects
    slots: list[Slot] = field(default_factory=list)  # free slots for parked cars
    lot_areas: list[tuple[float, float, float, float]] = field(default_factory=list)
    park_areas: list[tuple[float, float, float, float]] = field(default_factory=list)
    num_distractors: int = 0

    @property
    def xs(self) -> list[float]:
        """x of the roads running along y."""
        return [r.coord for r in self.roads if r.axis == 1]

    @property
    def ys(self) -> list[float]:
        return [r.coord for r in self.roads if r.axis == 0]

    def crossing_roads(self, road: Road) -> list[Road]:
        return sorted((r for r in self.roads if r.axis != road.axis), key=lambda r: r.coord)

    def in_intersection(self, x: np.ndarray, y: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """True where (x, y) lies within ``margin`` of the carriageway of two crossing roads."""
        x, y = np.asarray(x, float), np.asarray(y, float)
        near_x = np.zeros(x.shape, bool)
        near_y = np.zeros(x.shape, bool)
        for r in self.roads:
            if r.axis == 1:
                near_x |= np.abs(x - r.coord) <= r.carriage_half + margin
            else:
                near_y |= np.abs(y - r.coord) <= r.carriage_half + margin
        return near_x & near_y

    def ground_reflectivity(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Reflectivity of the ground at world (x, y): grass, sidewalk, asphalt, markings."""
        x, y = np.asarray(x, float), np.asarray(y, float)
        refl = np.full(x.shape, GRASS, np.float32)
        for x0, y0, x1, y1 in self.lot_areas:
            idx = np.flatnonzero((x >= x0) & (x <= x1) & (y >= y0) & (y <= y1))
            refl[idx] = LOT
            u = (x[idx] - x0) if (x1 - x0) >= (y1 - y0) else (y[idx] - y0)
            refl[idx[np.mod(u, 2.7) < 0.12]] = MARKING * 0.8  # slot lines every 2.7 m
        near = []
        for r in self.roads:  # sidewalks first, carriageways override them
            lat_all = (y - r.coord) if r.axis == 0 else (x - r.coord)
            idx = np.flatnonzero(np.abs(lat_all) <= r.half_width)
            along = (x if r.axis == 0 else y)[idx]
            idx = idx[(along >= r.lo) & (along <= r.hi)]
            lat = lat_all[idx]
            refl[idx[np.abs(lat) > r.carriage_half]] = SIDEWALK
            near.append((r, idx, lat))
        junction = self.in_intersection(x, y)
        for r, idx, lat in near:
            on = np.abs(lat) <= r.carriage_half
            idx, lat = idx[on], lat[on]
            along = (x if r.axis == 0 else y)[idx]
            refl[idx] = ASPHALT
            dashed = np.mod(along, 6.0) < 3.0
            alat = np.abs(lat)
            mark = (alat < 0.08) & (dashed if r.lanes == 1 else True)  # centre line
            if r.lanes == 2:
                mark |= (np.abs(alat - r.lane_width) < 0.07) & dashed
            mark |= np.abs(alat - r.lanes * r.lane_width) < 0.07  # edge lines
            mark &= ~junction[idx]
            refl[idx[mark]] = MARKING
        return refl


def _ground(rng: np.random.Generator, cfg: TownConfig) -> GroundField:
    k = 3
    lam = rng.uniform(*cfg.ground_wavelength, k)
    ang = rng.uniform(0, 2 * np.pi, k)
    amp = rng.dirichlet(np.ones(k)) * cfg.ground_amplitude * rng.uniform(0.4, 1.0)
    wave = (2 * np.pi / lam)[:, None] * np.c_[np.cos(ang), np.sin(ang)]
    return GroundField(amp, wave, rng.uniform(0, 2 * np.pi, k))


def _ground_mesh(ground: GroundField, x0: float, y0: float, x1: float, y1: float, step: float = 6.0) -> Mesh:
    xs = np.arange(x0, x1 + step, step)
    ys = np.arange(y0, y1 + step, step)
    gx, gy = np.meshgrid(xs, ys)
    v = np.c_[gx.ravel(), gy.ravel(), ground.height(gx.ravel(), gy.ravel())]
    nx = len(xs)
    i, j = np.meshgrid(np.arange(nx - 1), np.arange(len(ys) - 1))
    a = (j * nx + i).ravel()
    tris = np.concatenate([np.c_[a, a + 1, a + nx + 1], np.c_[a, a + nx + 1, a + nx]])
    return Mesh(v, tris.astype(np.int64), np.full(len(tris), GRASS, np.float32))


class _Placer:
    """Static objects of one town; helpers put them on the ground."""

    def __init__(self, rng: np.random.Generator, ground: GroundField) -> None:
        self.rng = rng
        self.ground = ground
        self.structures = MeshBuilder()
        self.distractors = MeshBuilder()
        self.num_distractors = 0

    def _base(self, cx: float, cy: float, radius: float) -> float:
        """Lowest ground height under a footprint (objects sink a little into slopes)."""
        pts = np.array([[cx, cy], [cx + radius, cy], [cx - radius, cy], [cx, cy + radius], [cx, cy - radius]])
        return float(self.ground.height(pts[:, 0], pts[:, 1]).min()) - 0.05

    def building(self, x0: float, y0: float, x1: float, y1: float, height: float) -> None:
        base = self._base((x0 + x1) / 2, (y0 + y1) / 2, max(x1 - x0, y1 - y0) / 2) - 0.3
        v, t = box((x0, y0, base), (x1, y1, base + 0.3 + height))
        self.structures.add(v, t, self.rng.uniform(0.2, 0.6))

    def wall(self, x0: float, y0: float, x1: float, y1: float, height: float) -> None:
        base = self._base((x0 + x1) / 2, (y0 + y1) / 2, max(x1 - x0, y1 - y0) / 2)
        v, t = box((x0, y0, base), (x1, y1, base + 0.05 + height))
        self.structures.add(v, t, self.rng.uniform(0.15, 0.5))

    def pole(self, x: float, y: float, height: float, radius: float = 0.12) -> None:
        v, t = cylinder(radius, height, 6)
        self.structures.add(v + [x, y, self._base(x, y, 0.2)], t, 0.45)

    def tree(self, x: float, y: float) -> None:
        rng = self.rng
        trunk_h = rng.uniform(2.0, 3.5)
        base = self._base(x, y, 0.3)
        v, t = cylinder(rng.uniform(0.12, 0.25), trunk_h + 0.5, 6)
        self.structures.add(v + [x, y, base], t, 0.25)
        r = rng.uniform(1.5, 3.2)
        ry, rz = r * rng.uniform(0.8, 1.2), r * rng.uniform(0.7, 1.0)
        v, t = blob(rng, (x, y, base + trunk_h + r * 0.7), (r, ry, rz), 0.25)
        self.structures.add(v, t, rng.uniform(0.15, 0.3))

    def distractor(self, x: float, y: float, yaw: float, kind: str | None = None) -> None:
        """A car-sized unlabelled object (never written to the labels)."""
        rng = self.rng
        kind = kind or str(rng.choice(["container", "crate", "dumpster", "trailer", "bush"],
                                      p=[0.2, 0.3, 0.2, 0.15, 0.15]))
        base = self._base(x, y, 2.0)
        if kind == "bush":
            rx, ry, rz = rng.uniform(1.5, 2.6), rng.uniform(0.8, 1.1), rng.uniform(0.6, 0.9)
            v, t = blob(rng, (0, 0, rz * 0.9), (rx, ry, rz), 0.2)
            c, s = np.cos(np.radians(yaw)), np.sin(np.radians(yaw))
            v = v @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]]).T + [x, y, base]
            self.distractors.add(v, t, rng.uniform(0.12, 0.3))
        else:
            size = {
                "container": (rng.choice([6.06, 4.5]), 2.44, rng.uniform(2.3, 2.6)),
                "crate": (rng.uniform(3.6, 5.0), rng.uniform(1.6, 2.1), rng.uniform(1.2, 1.8)),
                "dumpster": (rng.uniform(1.8, 3.8), rng.uniform(1.2, 1.8), rng.uniform(1.1, 1.6)),
                "trailer": (rng.uniform(3.5, 5.0), rng.uniform(1.7, 2.1), rng.uniform(1.3, 1.9)),
            }[kind]
            z0 = base + (0.35 if kind == "trailer" else 0.0)
            v, t = oriented_box(x, y, z0, size[0], size[1], size[2], yaw)
            self.distractors.add(v, t, rng.uniform(0.15, 0.75))
            if kind == "trailer":  # drawbar and wheels under the box
                v, t = oriented_box(x, y, base, size[0] * 0.5, size[1] * 0.9, 0.4, yaw)
                self.distractors.add(v, t, 0.08)
        self.num_distractors += 1


def _road_lines(rng: np.random.Generator, n_blocks: int, cfg: TownConfig) -> np.ndarray:
    widths = rng.uniform(*cfg.block_size, n_blocks)
    lines = np.concatenate([[0.0], np.cumsum(widths)])
    return np.round(lines - lines.mean(), 2)


def build_town(rng: np.random.Generator, cfg: TownConfig) -> Town:
    """Draw one town: roads, blocks, static meshes, free parking slots."""
    nbx = int(rng.integers(cfg.blocks[0], cfg.blocks[1] + 1))
    nby = int(rng.integers(cfg.blocks[0], cfg.blocks[1] + 1))
    xs, ys = _road_lines(rng, nbx, cfg), _road_lines(rng, nby, cfg)
    outer = rng.uniform(35.0, 55.0)
    x0, x1, y0, y1 = xs[0] - outer, xs[-1] + outer, ys[0] - outer, ys[-1] + outer
    ground = _ground(rng, cfg)
    roads: list[Road] = []
    for axis, coords, (lo, hi) in ((1, xs, (y0, y1)), (0, ys, (x0, x1))):
        for c in coords:
            roads.append(Road(axis=axis, coord=float(c), lanes=2 if rng.random() < cfg.two_lane_share else 1,
                              parking=bool(rng.random() < cfg.parking_lane_share),
                              sidewalk=float(rng.uniform(*cfg.sidewalk)), lo=lo - 80.0, hi=hi + 80.0,
                              lane_width=cfg.lane_width, parking_width=cfg.parking_lane_width))
    by_x = {r.coord: r for r in roads if r.axis == 1}
    by_y = {r.coord: r for r in roads if r.axis == 0}
    placer = _Placer(rng, ground)
    town = Town(roads=roads, bounds=(x0, y0, x1, y1), ground=ground,
                ground_mesh=_ground_mesh(ground, x0 - 150, y0 - 150, x1 + 150, y1 + 150),
                structure_mesh=Mesh.concat([]), distractor_mesh=Mesh.concat([]))

    # blocks: cells between road lines, plus the outer ring
    cx = [x0, *xs, x1]
    cy = [y0, *ys, y1]
    for i in range(len(cx) - 1):
        for j in range(len(cy) - 1):
            left, right = by_x.get(cx[i]), by_x.get(cx[i + 1])
            bottom, top = by_y.get(cy[j]), by_y.get(cy[j + 1])
            bx0 = cx[i] + (left.half_width if left else 0.0)
            bx1 = cx[i + 1] - (right.half_width if right else 0.0)
            by0 = cy[j] + (bottom.half_width if bottom else 0.0)
            by1 = cy[j + 1] - (top.half_width if top else 0.0)
            if bx1 - bx0 < 12 or by1 - by0 < 12:
                continue
            ring = not (left and right and bottom and top)
            kind = "buildings" if ring and rng.random() < 0.8 else str(
                rng.choice(["buildings", "lot", "park"], p=np.asarray(cfg.block_kinds) / sum(cfg.block_kinds)))
            edges = {"left": left is not None, "right": right is not None,
                     "bottom": bottom is not None, "top": top is not None}
            if kind == "buildings":
                _buildings(rng, cfg, placer, (bx0, by0, bx1, by1), edges)
            elif kind == "lot":
                _parking_lot(rng, placer, town, (bx0, by0, bx1, by1))
            else:
                _park(rng, cfg, placer, town, (bx0, by0, bx1, by1))

    _street_slots(rng, cfg, placer, town)
    _sidewalk_furniture(rng, cfg, placer, town)
    town.structure_mesh = placer.structures.build()
    town.distractor_mesh = placer.distractors.build()
    town.num_distractors = placer.num_distractors
    return town


def _buildings(rng: np.random.Generator, cfg: TownConfig, placer: _Placer,
               rect: tuple[float, float, float, float], edges: dict[str, bool]) -> None:
    """Buildings along the block edges (facing roads), alleys, walls and fences in the gaps."""
    bx0, by0, bx1, by1 = rect
    lo_h, hi_h = cfg.building_height
    max_depth = min(25.0, 0.5 * min(bx1 - bx0, by1 - by0))
    for edge in ("bottom", "top", "left", "right"):
        horizontal = edge in ("bottom", "top")
        a0, a1 = (bx0, bx1) if horizontal else (by0, by1)
        pos = a0
        while pos < a1 - 4:
            front = min(rng.uniform(8.0, 35.0), a1 - pos)
            depth = rng.uniform(8.0, max(8.5, max_depth))
            setback = rng.uniform(0.0, 5.0) if rng.random() < 0.5 else 0.0
            height = lo_h + (hi_h - lo_h) * rng.random() ** 1.5
            if not edges[edge]:  # back side of the outer ring: plain buildings, no setback
                setback = 0.0
            if edge == "bottom":
                placer.building(pos, by0 + setback, pos + front, by0 + setback + depth, height)
            elif edge == "top":
                placer.building(pos, by1 - setback - depth, pos + front, by1 - setback, height)
            elif edge == "left":
                placer.building(bx0 + setback, pos, bx0 + setback + depth, pos + front, height)
            else:
                placer.building(bx1 - setback - depth, pos, bx1 - setback, pos + front, height)
            pos += front
            if rng.random() < cfg.building_gap_share:
                gap = min(rng.uniform(3.0, 12.0), a1 - pos)
                if gap > 0.5 and rng.random() < cfg.wall_share and edges[edge]:
                    h = rng.uniform(1.0, 2.4)
                    t = rng.uniform(0.2, 0.4)
                    if edge == "bottom":
                        placer.wall(pos, by0, pos + gap, by0 + t, h)
                    elif edge == "top":
                        placer.wall(pos, by1 - t, pos + gap, by1, h)
                    elif edge == "left":
                        placer.wall(bx0, pos, bx0 + t, pos + gap, h)
                    else:
                        placer.wall(bx1 - t, pos, bx1, pos + gap, h)
                pos += gap


def _parking_lot(rng: np.random.Generator, placer: _Placer, town: Town,
                 rect: tuple[float, float, float, float]) -> None:
    """Rows of perpendicular slots along the longer side, aisles between row pairs."""
    bx0, by0, bx1, by1 = rect
    town.lot_areas.append(rect)
    along_x = (bx1 - bx0) >= (by1 - by0)
    (a0, a1), (c0, c1) = ((bx0, bx1), (by0, by1)) if along_x else ((by0, by1), (bx0, bx1))
    depth, aisle, width = 5.4, 6.5, 2.7
    c = c0 + 1.0
    row = 0
    while c + depth <= c1 - 1.0:
        centre_c = c + depth / 2
        facing = 90.0 if row % 2 == 0 else -90.0  # nose towards the aisle side
        n = int((a1 - a0 - 2.0) // width)
        for k in range(n):
            centre_a = a0 + 1.0 + (k + 0.5) * width
            x, y = (centre_a, centre_c) if along_x else (centre_c, centre_a)
            yaw = facing if along_x else facing - 90.0
            town.slots.append(Slot(x, y, yaw, depth, width, "lot"))
        c += depth + (aisle if row % 2 == 0 else 0.3)
        row += 1
    # a few lamps and perhaps a fence on one side
    for _ in range(int(rng.integers(1, 4))):
        placer.pole(rng.uniform(bx0 + 1, bx1 - 1), rng.uniform(by0 + 0.3, by0 + 0.8), rng.uniform(6, 9), 0.1)
    if rng.random() < 0.5:
        placer.wall(bx0, by1 - 0.1, bx1, by1, rng.uniform(1.2, 2.0))


def _park(rng: np.random.Generator, cfg: TownConfig, placer: _Placer, town: Town,
          rect: tuple[float, float, float, float]) -> None:
    bx0, by0, bx1, by1 = rect
    town.park_areas.append(rect)
    taken: list[tuple[float, float, float]] = []

    def free(x: float, y: float, r: float) -> bool:
        return all((x - a) ** 2 + (y - b) ** 2 > (r + c) ** 2 for a, b, c in taken)

    for _ in range(int(rng.integers(*cfg.park_bushes))):
        for _ in range(20):
            x, y = rng.uniform(bx0 + 3, bx1 - 3), rng.uniform(by0 + 3, by1 - 3)
            if free(x, y, 3.0):
                taken.append((x, y, 3.0))
                placer.distractor(x, y, rng.uniform(-180, 180), "bush" if rng.random() < 0.7 else None)
                break
    for _ in range(int(rng.integers(4, 12))):
        x, y = rng.uniform(bx0 + 2, bx1 - 2), rng.uniform(by0 + 2, by1 - 2)
        if free(x, y, 3.5):
            taken.append((x, y, 3.5))
            placer.tree(x, y)


def _street_slots(rng: np.random.Generator, cfg: TownConfig, placer: _Placer, town: Town) -> None:
    """Slots along parking lanes (outside intersections and inside the town); a few hold distractors."""
    x0, y0, x1, y1 = town.bounds
    for r in town.roads:
        if not r.parking:
            continue
        lo, hi = (x0, x1) if r.axis == 0 else (y0, y1)
        for side in (-1.0, 1.0):
            lat = r.coord + side * r.parking_offset()
            # traffic on this side drives towards +axis when side is -1 for axis 0, +1 for axis 1
            if r.axis == 0:
                yaw = 0.0 if side < 0 else 180.0
            else:
                yaw = 90.0 if side > 0 else -90.0
            pos = lo + rng.uniform(0.0, 3.0)
            while pos < hi - 3.0:
                length = rng.uniform(5.6, 6.8)
                centre = pos + length / 2
                x, y = (centre, lat) if r.axis == 0 else (lat, centre)
                if not town.in_intersection(x, y, margin=length / 2 + 3.0):
                    if rng.random() < cfg.distractor_slot_share:
                        placer.distractor(x, y, yaw + rng.normal(0, 2.0),
                                          str(rng.choice(["dumpster", "crate", "trailer", "container"],
                                                         p=[0.4, 0.3, 0.2, 0.1])))
                    else:
                        town.slots.append(Slot(x, y, yaw, length, r.parking_width, "street"))
                pos += length


def _sidewalk_furniture(rng: np.random.Generator, cfg: TownConfig, placer: _Placer, town: Town) -> None:
    """Lamp poles and trees on the sidewalks, kept clear of intersections."""
    x0, y0, x1, y1 = town.bounds
    for r in town.roads:
        lo, hi = (x0, x1) if r.axis == 0 else (y0, y1)
        for side in (-1.0, 1.0):
            lat = r.coord + side * (r.carriage_half + 0.6)
            trees = rng.random() < cfg.tree_share
            pos = lo + rng.uniform(0, 10)
            while pos < hi:
                x, y = (pos, lat) if r.axis == 0 else (lat, pos)
                if not town.in_intersection(x, y, margin=4.0):
                    placer.pole(x, y, rng.uniform(6.0, 9.0))
                pos += rng.uniform(25.0, 40.0)
            if trees:
                pos = lo + rng.uniform(0, 8)
                lat_t = r.coord + side * (r.carriage_half + min(1.4, r.sidewalk / 2))
                while pos < hi:
                    x, y = (pos, lat_t) if r.axis == 0 else (lat_t, pos)
                    if not town.in_intersection(x, y, margin=5.0):
                        placer.tree(x, y)
                    pos += rng.uniform(8.0, 16.0)
