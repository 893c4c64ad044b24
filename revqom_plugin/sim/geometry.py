"""Triangle meshes and poses for the simulator (metres, degrees).

Poses follow OpenCOOD / CARLA: ``[x, y, z, roll, yaw, pitch]`` in degrees, turned into a
4 x 4 matrix exactly as ``opencood.utils.transformation_utils.x_to_world`` does, so that
whatever the simulator places in the world is where OpenCOOD's own utilities expect it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Iterable, Sequence

import numpy as np


def pose_to_matrix(pose: Sequence[float]) -> np.ndarray:
    """4 x 4 local-to-world matrix of ``[x, y, z, roll, yaw, pitch]`` (metres, degrees).

    Same rotation as OpenCOOD's ``x_to_world`` (CARLA convention): positive pitch lifts
    the local x axis, positive yaw turns x towards y, positive roll lowers the local y axis.
    """
    x, y, z, roll, yaw, pitch = (float(v) for v in pose)
    cy, sy = np.cos(np.radians(yaw)), np.sin(np.radians(yaw))
    cr, sr = np.cos(np.radians(roll)), np.sin(np.radians(roll))
    cp, sp = np.cos(np.radians(pitch)), np.sin(np.radians(pitch))
    m = np.identity(4)
    m[:3, 3] = (x, y, z)
    m[0, 0] = cp * cy
    m[0, 1] = cy * sp * sr - sy * cr
    m[0, 2] = -cy * sp * cr - sy * sr
    m[1, 0] = sy * cp
    m[1, 1] = sy * sp * sr + cy * cr
    m[1, 2] = -sy * sp * cr + cy * sr
    m[2, 0] = sp
    m[2, 1] = -cp * sr
    m[2, 2] = cp * cr
    return m


def tilt_from_gradient(grad: Sequence[float], yaw_deg: float) -> tuple[float, float]:
    """(roll, pitch) in degrees that lay a vehicle with heading ``yaw_deg`` on a slope.

    ``grad`` is the ground gradient (dz/dx, dz/dy). With :func:`pose_to_matrix` the local
    x axis rises by sin(pitch) and the local y axis by -cos(pitch) sin(roll).
    """
    c, s = np.cos(np.radians(yaw_deg)), np.sin(np.radians(yaw_deg))
    forward = grad[0] * c + grad[1] * s
    lateral = -grad[0] * s + grad[1] * c
    pitch = np.degrees(np.arctan(forward))
    roll = -np.degrees(np.arcsin(np.clip(lateral / np.sqrt(1 + lateral**2) / np.cos(np.radians(pitch)), -1, 1)))
    return float(roll), float(pitch)


@dataclass
class Mesh:
    """Triangles with one reflectivity (0..1) per triangle."""

    vertices: np.ndarray  # (V, 3) float64
    triangles: np.ndarray  # (T, 3) int64
    reflectivity: np.ndarray  # (T,) float32

    def transformed(self, matrix: np.ndarray) -> "Mesh":
        v = self.vertices @ matrix[:3, :3].T + matrix[:3, 3]
        return Mesh(v, self.triangles, self.reflectivity)

    @property
    def num_triangles(self) -> int:
        return int(len(self.triangles))

    @staticmethod
    def concat(meshes: Iterable["Mesh"]) -> "Mesh":
        meshes = [m for m in meshes if m.num_triangles]
        if not meshes:
            return Mesh(np.zeros((0, 3)), np.zeros((0, 3), np.int64), np.zeros(0, np.float32))
        offsets = np.cumsum([0] + [len(m.vertices) for m in meshes[:-1]])
        return Mesh(
            np.concatenate([m.vertices for m in meshes]),
            np.concatenate([m.triangles + o for m, o in zip(meshes, offsets, strict=True)]),
            np.concatenate([m.reflectivity for m in meshes]).astype(np.float32),
        )


@dataclass
class MeshBuilder:
    """Accumulates parts (each with its reflectivity) into one :class:`Mesh`."""

    parts: list[Mesh] = field(default_factory=list)

    def add(self, vertices: np.ndarray, triangles: np.ndarray, reflectivity: float | np.ndarray) -> None:
        triangles = np.asarray(triangles, np.int64)
        refl = np.broadcast_to(np.asarray(reflectivity, np.float32), (len(triangles),)).copy()
        self.parts.append(Mesh(np.asarray(vertices, np.float64), triangles, refl))

    def add_mesh(self, mesh: Mesh) -> None:
        self.parts.append(mesh)

    def build(self) -> Mesh:
        return Mesh.concat(self.parts)


# corner order of hexahedra: bottom 0-3 counter-clockwise, top 4-7 above them
_HEX_FACES = np.array([
    [0, 2, 1], [0, 3, 2],  # bottom
    [4, 5, 6], [4, 6, 7],  # top
    [0, 1, 5], [0, 5, 4],  # side 0-1
    [1, 2, 6], [1, 6, 5],  # side 1-2
    [2, 3, 7], [2, 7, 6],  # side 2-3
    [3, 0, 4], [3, 4, 7],  # side 3-0
])


def hexahedron(corners: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Vertices and 12 triangles of a convex hexahedron (bottom 4 corners, then top 4).

    Triangle order: bottom (2), top (2), then the four sides (2 each).
    """
    return np.asarray(corners, np.float64), _HEX_FACES.copy()


def box(lo: Sequence[float], hi: Sequence[float]) -> tuple[np.ndarray, np.ndarray]:
    """Axis-aligned box from corner ``lo`` to corner ``hi``."""
    x0, y0, z0 = lo
    x1, y1, z1 = hi
    c = np.array([[x0, y0, z0], [x1, y0, z0], [x1, y1, z0], [x0, y1, z0],
                  [x0, y0, z1], [x1, y0, z1], [x1, y1, z1], [x0, y1, z1]])
    return hexahedron(c)


def oriented_box(cx: float, cy: float, z0: float, length: float, width: float, height: float,
                 yaw_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """Box of the given size, bottom at ``z0``, centred at (cx, cy), turned by ``yaw_deg``."""
    v, t = box((-length / 2, -width / 2, 0.0), (length / 2, width / 2, height))
    c, s = np.cos(np.radians(yaw_deg)), np.sin(np.radians(yaw_deg))
    rot = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
    return v @ rot.T + np.array([cx, cy, z0]), t


def prism_xz(profile: np.ndarray, y0: float, y1: float) -> tuple[np.ndarray, np.ndarray]:
    """Extrude a convex side profile (points (x, z), counter-clockwise) from y0 to y1."""
    profile = np.asarray(profile, np.float64)
    n = len(profile)
    v = np.concatenate([np.c_[profile[:, 0], np.full(n, y0), profile[:, 1]],
                        np.c_[profile[:, 0], np.full(n, y1), profile[:, 1]]])
    tris = []
    for i in range(1, n - 1):  # caps (fans)
        tris.append([0, i, i + 1])
        tris.append([n, n + i + 1, n + i])
    for i in range(n):  # sides
        j = (i + 1) % n
        tris.append([i, j, n + j])
        tris.append([i, n + j, n + i])
    return v, np.array(tris, np.int64)


def cylinder(radius: float, height: float, segments: int = 8) -> tuple[np.ndarray, np.ndarray]:
    """Vertical prism with ``segments`` sides, bottom centre at the origin."""
    a = np.linspace(0, 2 * np.pi, segments, endpoint=False)
    ring = np.c_[radius * np.cos(a), radius * np.sin(a)]
    v = np.concatenate([np.c_[ring, np.zeros(segments)], np.c_[ring, np.full(segments, height)]])
    tris = []
    n = segments
    for i in range(1, n - 1):
        tris.append([0, i + 1, i])
        tris.append([n, n + i, n + i + 1])
    for i in range(n):
        j = (i + 1) % n
        tris.append([i, j, n + j])
        tris.append([i, n + j, n + i])
    return v, np.array(tris, np.int64)


def _icosahedron() -> tuple[np.ndarray, np.ndarray]:
    p = (1 + 5 ** 0.5) / 2
    v = np.array([[-1, p, 0], [1, p, 0], [-1, -p, 0], [1, -p, 0], [0, -1, p], [0, 1, p],
                  [0, -1, -p], [0, 1, -p], [p, 0, -1], [p, 0, 1], [-p, 0, -1], [-p, 0, 1]], float)
    f = np.array([[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9], [5, 11, 4],
                  [11, 10, 2], [10, 7, 6], [7, 1, 8], [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8],
                  [3, 8, 9], [4, 9, 5], [2, 4, 11], [6, 2, 10], [8, 6, 7], [9, 8, 1]])
    return v / np.linalg.norm(v, axis=1, keepdims=True), f


def icosphere(subdivisions: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Unit sphere, 20 * 4**subdivisions triangles."""
    v, f = _icosahedron()
    for _ in range(subdivisions):
        verts = list(v)
        cache: dict[tuple[int, int], int] = {}

        def mid(a: int, b: int, verts: list = verts, cache: dict = cache) -> int:
            key = (min(a, b), max(a, b))
            if key not in cache:
                m = (verts[a] + verts[b]) / 2
                verts.append(m / np.linalg.norm(m))
                cache[key] = len(verts) - 1
            return cache[key]

        new = []
        for a, b, c in f:
            ab, bc, ca = mid(a, b), mid(b, c), mid(c, a)
            new += [[a, ab, ca], [b, bc, ab], [c, ca, bc], [ab, bc, ca]]
        v, f = np.array(verts), np.array(new)
    return v, f.astype(np.int64)


_UNIT_SPHERE = icosphere(1)


def blob(rng: np.random.Generator, centre: Sequence[float], radii: Sequence[float],
         roughness: float = 0.15) -> tuple[np.ndarray, np.ndarray]:
    """Irregular ellipsoid (bushes, tree crowns): a unit icosphere with radial noise."""
    v, f = _UNIT_SPHERE
    scale = 1.0 + roughness * rng.uniform(-1, 1, (len(v), 1))
    return v * scale * np.asarray(radii) + np.asarray(centre), f.copy()


def obb_corners_2d(x: np.ndarray, y: np.ndarray, yaw_deg: np.ndarray, length: float,
                   width: float) -> np.ndarray:
    """(..., 4, 2) footprint corners of boxes centred at (x, y)."""
    c, s = np.cos(np.radians(yaw_deg)), np.sin(np.radians(yaw_deg))
    hl, hw = length / 2, width / 2
    local = np.array([[hl, hw], [-hl, hw], [-hl, -hw], [hl, -hw]])
    cx = np.asarray(x)[..., None] + local[:, 0] * np.asarray(c)[..., None] - local[:, 1] * np.asarray(s)[..., None]
    cy = np.asarray(y)[..., None] + local[:, 0] * np.asarray(s)[..., None] + local[:, 1] * np.asarray(c)[..., None]
    return np.stack([cx, cy], -1)


def obb_overlap(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Separating-axis test of footprints ``a`` and ``b`` (..., 4, 2): True where they overlap."""
    overlap = np.ones(np.broadcast_shapes(a.shape[:-2], b.shape[:-2]), bool)
    for poly in (a, b):
        for i in range(2):
            edge = poly[..., i + 1, :] - poly[..., i, :]
            axis = np.stack([-edge[..., 1], edge[..., 0]], -1)[..., None, :]
            pa = np.sum(a * axis, -1)
            pb = np.sum(b * axis, -1)
            overlap &= ~((pa.max(-1) < pb.min(-1)) | (pb.max(-1) < pa.min(-1)))
    return overlap
