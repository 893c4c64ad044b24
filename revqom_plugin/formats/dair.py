"""The DAIR-V2X-C cooperative layout: paths, calibration chains, point clouds, split files.

Read by :class:`revqom_plugin.opencood.datasets.IntermediateFusionDatasetDAIR` and written
by :mod:`revqom_plugin.sim.dair` (and the tests' tiny fixture), so both sides agree on
every name and convention. ``<v>`` / ``<i>`` are 6-digit vehicle / infrastructure frame
ids (the stems of the point-cloud paths)::

    root/cooperative/data_info.json                              frame pairs (FRAME_KEYS, system_error_offset)
    root/cooperative/label_world/<v>.json                        world-frame boxes (world_8_points)
    root/vehicle-side/velodyne/<v>.pcd                           x y z intensity (0..255)
    root/vehicle-side/calib/lidar_to_novatel/<v>.json            {"transform": {rotation, translation}}
    root/vehicle-side/calib/novatel_to_world/<v>.json            {rotation, translation}
    root/infrastructure-side/velodyne/<i>.pcd                    x y z intensity
    root/infrastructure-side/calib/virtuallidar_to_world/<i>.json
    root/<split>.json                                            vehicle frame ids (train, val, test)

Geometry: vehicle LiDAR -> world is ``novatel_to_world @ lidar_to_novatel``;
infrastructure LiDAR -> world is ``virtuallidar_to_world`` with ``system_error_offset``'s
``delta_x`` / ``delta_y`` (metres) added to the translation (DAIR's manual correction).
Rotations are 3 x 3, translations 3 x 1 (``[[x], [y], [z]]``) or flat. Corners of
``world_8_points`` are in DAIR's order: bottom face (+l,+w), (+l,-w), (-l,-w), (-l,+w),
then the top face alike.
"""

from __future__ import annotations

import io
import json
import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import UserError, require

#: agent id of the vehicle (the ego) and of the infrastructure
VEHICLE_ID = 0
INFRA_ID = 1
#: default factor for DAIR's 0..255 intensities (the public loaders divide by 256)
INTENSITY_SCALE = 1.0 / 256.0
#: metres added below and above the label range's z limits (as the public loaders)
LABEL_Z_MARGIN = 1.0

DATA_INFO = "cooperative/data_info.json"
LABEL_WORLD = "cooperative/label_world/{}.json"
VEHICLE_PCD = "vehicle-side/velodyne/{}.pcd"
INFRA_PCD = "infrastructure-side/velodyne/{}.pcd"
VEHICLE_LIDAR_TO_NOVATEL = "vehicle-side/calib/lidar_to_novatel/{}.json"
VEHICLE_NOVATEL_TO_WORLD = "vehicle-side/calib/novatel_to_world/{}.json"
INFRA_LIDAR_TO_WORLD = "infrastructure-side/calib/virtuallidar_to_world/{}.json"
#: the keys every ``data_info.json`` entry must have
FRAME_KEYS = ("vehicle_pointcloud_path", "infrastructure_pointcloud_path", "cooperative_label_path")
#: DAIR's corner order in the box frame (x = +l/2 forward, y = +w/2 left, z = +h/2 up)
CORNER_SIGNS = np.array([[1, 1, -1], [1, -1, -1], [-1, -1, -1], [-1, 1, -1],
                         [1, 1, 1], [1, -1, 1], [-1, -1, 1], [-1, 1, 1]], np.float64)


class DairFormatError(UserError, ValueError):
    """A DAIR-V2X file is missing a key or holds a value of the wrong shape."""


def layout_folders(root: Path) -> list[Path]:
    """The folders a DAIR-V2X-C layout writes files into (labels, point clouds, calibration)."""
    templates = (LABEL_WORLD, VEHICLE_PCD, INFRA_PCD, VEHICLE_LIDAR_TO_NOVATEL, VEHICLE_NOVATEL_TO_WORLD,
                 INFRA_LIDAR_TO_WORLD)
    return [Path(root) / Path(t).parent for t in templates]


def split_file(split_name: str) -> str:
    """DAIR's name of a split's id list: ``validate`` -> ``val.json``, else ``<name>.json``."""
    return f"{'val' if split_name == 'validate' else split_name}.json"


def frame_id(relative_path: str) -> str:
    """The frame id of a data_info path (its file stem)."""
    return Path(str(relative_path)).stem


def frame_entry(vehicle_id: str, infra_id: str, offset: Mapping[str, float] | str) -> dict[str, Any]:
    """One ``data_info.json`` entry of a frame pair (relative paths; images are named, not written)."""
    return {
        "infrastructure_image_path": f"infrastructure-side/image/{infra_id}.jpg",
        "infrastructure_pointcloud_path": INFRA_PCD.format(infra_id),
        "vehicle_image_path": f"vehicle-side/image/{vehicle_id}.jpg",
        "vehicle_pointcloud_path": VEHICLE_PCD.format(vehicle_id),
        "cooperative_label_path": LABEL_WORLD.format(vehicle_id),
        "system_error_offset": dict(offset) if isinstance(offset, Mapping) else offset,
    }


# --------------------------------------------------------------------------------------
# JSON and calibration
# --------------------------------------------------------------------------------------


def read_json(path: str | os.PathLike[str], what: str = "file") -> Any:
    """Load a JSON file; errors name ``what`` and the path."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"DAIR-V2X {what} not found: {path}")
    try:
        with open(path, encoding="utf-8") as handle:
            return json.load(handle)
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
        raise DairFormatError(f"DAIR-V2X {what} {path} is not valid JSON: {error}") from error


def write_json(path: str | os.PathLike[str], value: Any) -> None:
    """Write ``value`` as one line of JSON."""
    with open(path, "w", encoding="utf-8") as handle:
        json.dump(value, handle)


def calib_json(matrix: np.ndarray, rounded: bool = False) -> dict[str, Any]:
    """``{"rotation": 3x3, "translation": 3x1}`` of a 4 x 4 rigid transform; ``rounded``
    (1e-10 for rotations, micrometres for translations) gives stable bytes."""
    if not rounded:
        return {"rotation": matrix[:3, :3].tolist(), "translation": matrix[:3, 3:4].tolist()}
    return {"rotation": [[round(float(v), 10) + 0.0 for v in row] for row in matrix[:3, :3]],
            "translation": [[round(float(v), 6) + 0.0] for v in matrix[:3, 3]]}


def rigid_from_calib(calib: Any, path: str | os.PathLike[str] = "<calib>") -> np.ndarray:
    """4 x 4 matrix from a DAIR calib mapping with ``rotation`` (3x3) and ``translation``.

    ``{"transform": {...}}`` (the ``lidar_to_novatel`` layout) is unwrapped. Raises
    :class:`DairFormatError` naming ``path`` for missing keys or wrong shapes.
    """
    if isinstance(calib, Mapping) and "rotation" not in calib and isinstance(calib.get("transform"), Mapping):
        calib = calib["transform"]
    if not isinstance(calib, Mapping) or "rotation" not in calib or "translation" not in calib:
        raise DairFormatError(f"{path}: expected 'rotation' and 'translation' (or 'transform' holding them)")
    try:
        rotation = np.asarray(calib["rotation"], dtype=np.float64).reshape(3, 3)
        translation = np.asarray(calib["translation"], dtype=np.float64).reshape(3)
    except (TypeError, ValueError) as error:
        raise DairFormatError(f"{path}: rotation must be 3x3 and translation 3 values: {error}") from error
    if not (np.all(np.isfinite(rotation)) and np.all(np.isfinite(translation))):
        raise DairFormatError(f"{path}: non-finite rotation or translation")
    matrix = np.eye(4)
    matrix[:3, :3] = rotation
    matrix[:3, 3] = translation
    return matrix


def rigid_inverse(matrix: np.ndarray) -> np.ndarray:
    """Inverse of a 4 x 4 rigid transform (rotation transposed)."""
    inverse = np.eye(4)
    inverse[:3, :3] = matrix[:3, :3].T
    inverse[:3, 3] = -matrix[:3, :3].T @ matrix[:3, 3]
    return inverse


def vehicle_lidar_to_world(lidar_to_novatel: Any, novatel_to_world: Any,
                           paths: Sequence[str | os.PathLike[str]] = ("<lidar_to_novatel>", "<novatel_to_world>")
                           ) -> np.ndarray:
    """Vehicle LiDAR -> world: ``T_world_novatel @ T_novatel_lidar``."""
    return rigid_from_calib(novatel_to_world, paths[1]) @ rigid_from_calib(lidar_to_novatel, paths[0])


def offset_deltas(system_error_offset: Any, where: str) -> tuple[float, float]:
    """``(delta_x, delta_y)`` in metres of a ``system_error_offset`` (``""`` or None: no offset)."""
    if system_error_offset in (None, ""):
        return 0.0, 0.0
    if not isinstance(system_error_offset, Mapping):
        raise DairFormatError(f"{where}: system_error_offset must be a mapping or '', got {system_error_offset!r}")
    try:
        return float(system_error_offset.get("delta_x", 0.0)), float(system_error_offset.get("delta_y", 0.0))
    except (TypeError, ValueError) as error:
        raise DairFormatError(f"{where}: invalid system_error_offset {system_error_offset!r}") from error


def infra_lidar_to_world(virtuallidar_to_world: Any, system_error_offset: Any = None,
                         path: str | os.PathLike[str] = "<virtuallidar_to_world>") -> np.ndarray:
    """Infrastructure LiDAR -> world, ``delta_x`` / ``delta_y`` added to the translation."""
    matrix = rigid_from_calib(virtuallidar_to_world, path)
    dx, dy = offset_deltas(system_error_offset, str(path))
    matrix[0, 3] += dx
    matrix[1, 3] += dy
    return matrix


def written_infra_calib(infra_to_world: np.ndarray, offset: Mapping[str, float]) -> np.ndarray:
    """The ``virtuallidar_to_world`` a writer stores for the true ``infra_to_world``: the
    translation minus the offset, which :func:`infra_lidar_to_world` adds back."""
    written = np.array(infra_to_world, dtype=np.float64)
    written[0, 3] -= offset["delta_x"]
    written[1, 3] -= offset["delta_y"]
    return written


def matrix_to_pose(matrix: np.ndarray) -> list[float]:
    """OpenCOOD pose ``[x, y, z, roll, yaw, pitch]`` (metres, degrees) of a 4 x 4 rigid transform.

    The inverse of ``opencood.utils.transformation_utils.x_to_world`` (for a proper
    rotation; pitch within +-90 degrees).
    """
    m = np.asarray(matrix, dtype=np.float64)
    yaw = math.degrees(math.atan2(m[1, 0], m[0, 0]))
    pitch = math.degrees(math.atan2(m[2, 0], math.hypot(m[0, 0], m[1, 0])))
    roll = math.degrees(math.atan2(-m[2, 1], m[2, 2]))
    return [float(m[0, 3]), float(m[1, 3]), float(m[2, 3]), roll, yaw, pitch]


def label_limits(label_range: Sequence[float]) -> np.ndarray:
    """``[x_min, y_min, z_min, x_max, y_max, z_max]`` with the z limits widened by
    :data:`LABEL_Z_MARGIN` on each side: the box a label's corners must lie in."""
    limits = np.asarray(label_range, dtype=np.float64).copy()
    limits[2] -= LABEL_Z_MARGIN
    limits[5] += LABEL_Z_MARGIN
    return limits


def load_split(path: str | os.PathLike[str], train: bool) -> list[str]:
    """Vehicle frame ids of a split file: a JSON list, or DAIR's split-data mapping."""
    data = read_json(path, "split file")
    if isinstance(data, Mapping):
        key = "train" if train else "val"
        block = data.get("cooperative_split", data)
        if not isinstance(block, Mapping) or key not in block:
            raise DairFormatError(f"split file {path}: expected a list of frame ids or "
                                  f"{{'cooperative_split': {{'{key}': [...]}}}}")
        data = block[key]
    if not isinstance(data, list) or not all(isinstance(x, (str, int)) for x in data):
        raise DairFormatError(f"split file {path} must hold a list of frame ids")
    return [str(x) for x in data]


# --------------------------------------------------------------------------------------
# point clouds
# --------------------------------------------------------------------------------------

_PCD_HEADER = ("# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\nFIELDS x y z intensity\n"
               "SIZE 4 4 4 4\nTYPE F F F F\nCOUNT 1 1 1 1\nWIDTH {n}\nHEIGHT 1\n"
               "VIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\nDATA {data}\n")


def write_pcd(path: str | os.PathLike[str], points: np.ndarray, ascii_data: bool = False) -> None:
    """PCD v0.7 with fields x y z intensity (float32), binary or ascii (4 decimals for xyz)."""
    points = np.ascontiguousarray(points, dtype=np.float32)
    header = _PCD_HEADER.format(n=len(points), data="ascii" if ascii_data else "binary")
    if not ascii_data:
        Path(path).write_bytes(header.encode("ascii") + points.tobytes())
        return
    buf = io.StringIO()
    np.savetxt(buf, points.astype(np.float64), fmt=["%.4f", "%.4f", "%.4f", "%.0f"])
    Path(path).write_text(header + buf.getvalue(), encoding="ascii")


def read_dair_pcd(path: str | os.PathLike[str], intensity_scale: float = INTENSITY_SCALE) -> np.ndarray:
    """Points [N, 4] float32 (x, y, z in metres, intensity * ``intensity_scale``) of a DAIR ``.pcd``.

    Read with open3d's tensor API, which keeps the ``intensity`` field; a file without it
    (or an open3d without the tensor API, which reads xyz only) gets intensity 0. Rows
    with NaN/inf are dropped.

    Raises:
        FileNotFoundError: no such file.
        DairFormatError: open3d reads no points from it.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"DAIR-V2X point cloud not found: {path}")
    o3d = require("open3d")

    xyz = intensity = None
    tensor_io = getattr(getattr(o3d, "t", None), "io", None)
    if tensor_io is not None:
        cloud = tensor_io.read_point_cloud(str(path))
        if "positions" in cloud.point:
            xyz = cloud.point.positions.numpy()
            if "intensity" in cloud.point:
                intensity = cloud.point.intensity.numpy().reshape(-1)
    else:  # pragma: no cover - open3d < 0.13
        legacy = o3d.io.read_point_cloud(str(path))
        if legacy.has_points():
            xyz = np.asarray(legacy.points)
    if xyz is None or len(xyz) == 0:
        raise DairFormatError(f"no points could be read from {path} (not a valid .pcd file?)")
    xyz = np.asarray(xyz, dtype=np.float32).reshape(-1, 3)
    if intensity is None:
        intensity = np.zeros(len(xyz), dtype=np.float32)
    else:
        intensity = np.asarray(intensity, dtype=np.float32) * np.float32(intensity_scale)
    points = np.concatenate([xyz, intensity[:, None]], axis=1)
    return points[np.all(np.isfinite(points), axis=1)]
