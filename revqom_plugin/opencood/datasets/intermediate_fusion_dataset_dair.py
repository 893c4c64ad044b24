"""DAIR-V2X-C (cooperative vehicle + infrastructure) for OpenCOOD's intermediate fusion.

Use it as ``fusion.core_method: IntermediateFusionDatasetDAIR`` in a hypes file; the
tools build it through :func:`revqom_plugin.opencood.datasets.build_dataset` (OpenCOOD
main and opencoodx have no DAIR loader; the Where2comm and HEAL forks do).

Hypes keys (the convention of the Where2comm / HEAL DAIR loaders)
-----------------------------------------------------------------
``data_dir``
    The DAIR-V2X-C root (``cooperative-vehicle-infrastructure``), the folder that holds
    ``cooperative/``, ``vehicle-side/`` and ``infrastructure-side/``. Every path below is
    relative to it.
``root_dir`` / ``validate_dir``
    NOT folders: the *split files* of the training / validation set (``train.json``,
    ``val.json``), each a JSON list of vehicle frame ids (``["000010", "000011", ...]``).
    DAIR's own ``cooperative-split-data.json`` is accepted too: its
    ``cooperative_split.train`` (training) or ``cooperative_split.val`` (validation)
    list is used.
``fusion.args``
    ``proj_first`` (default true: each agent's points are moved into the ego frame before
    voxelisation, and ``pairwise_t_matrix`` is the identity), ``clip_pc`` (default false:
    when true keep only the vehicle points with x > 0, the camera-visible half, as the
    Where2comm loader does), ``intensity_scale`` (default 1/256, as the public loaders
    divide DAIR's 0..255 intensities), ``label_types`` (default: every object of the
    label file; else a list such as ``[Car, Van, Truck, Bus]``). ``fusion.args: []`` (the
    shipped OpenCOOD hypes) means all defaults.
``preprocess.cav_lidar_range``
    Points outside it (in the ego frame when ``proj_first``) are dropped before
    voxelisation.
``postprocess.anchor_args.cav_lidar_range``
    The label range: a box is kept when its 8 corners, in the ego frame, lie inside it
    with the z limits widened by ``LABEL_Z_MARGIN`` (1 m) on each side (as the public
    loaders do). ``postprocess.order`` (``hwl``/``lwh``) and ``max_num`` as in OpenCOOD.
    ``anchor_args`` W/H/D that OpenCOOD's ``load_point_pillar_params`` truncated by
    float error (DAIR's 201.6 m / 0.4 m gives 503 instead of 504) are corrected in place
    to match the pillar grid (:func:`snap_anchor_grid`).
``train_params.max_cav``
    Size of the padded per-agent tensors; default 2, must be >= 2.

Files read (``<v>`` = vehicle frame id, ``<i>`` = infrastructure frame id)
--------------------------------------------------------------------------
* ``cooperative/data_info.json``: a list of frame pairs with ``vehicle_pointcloud_path``,
  ``infrastructure_pointcloud_path``, ``cooperative_label_path`` (relative to
  ``data_dir``) and ``system_error_offset`` (``{"delta_x", "delta_y"}`` in metres, or
  ``""`` for none). ``<v>`` / ``<i>`` are the file stems of the two point cloud paths
  (DAIR names image, point cloud and calib files of a frame alike; the public loaders
  take the stems of the image paths, which are the same ids).
* ``vehicle-side/calib/lidar_to_novatel/<v>.json`` (``{"transform": {"rotation",
  "translation"}}``) and ``vehicle-side/calib/novatel_to_world/<v>.json``
  (``{"rotation", "translation"}``): vehicle LiDAR -> world is
  ``T_world_novatel @ T_novatel_lidar``.
* ``infrastructure-side/calib/virtuallidar_to_world/<i>.json`` (``{"rotation",
  "translation"}``): infrastructure LiDAR -> world, with ``system_error_offset``'s
  ``delta_x`` / ``delta_y`` added to the translation (DAIR's manual correction of the
  relative calibration).
  Rotations are 3 x 3, translations 3 x 1 (``[[x], [y], [z]]``) or flat.
* ``cooperative/label_world/<v>.json``: a list of objects in the world frame; each one's
  ``world_8_points`` (8 x 3, DAIR's corner order: bottom face (+l,+w), (+l,-w), (-l,-w),
  (-l,+w), then the top face in the same order) is moved into the ego frame and turned
  into ``(x, y, z, h, w, l, yaw)`` by OpenCOOD's ``corner_to_center``. DAIR documents
  that the other 3D fields of the cooperative labels (``3d_location``,
  ``3d_dimensions``, ``rotation``) are not reliable, so they are not read. Object ids
  are the positions in the label file (DAIR-V2X-C has no track ids).
* the two ``.pcd`` files, read with open3d's tensor API: x, y, z and, when the file has
  an ``intensity`` field, intensity times ``intensity_scale`` (else 0); rows with a
  non-finite value are dropped.

Agents and batches
------------------
Agent 0 is the vehicle (the ego), agent 1 the infrastructure. The labels are loaded once,
from the cooperative label file, in the ego frame. No communication-range cut is applied
(both agents are always used, as in the public loaders). Items and batches carry the keys
of OpenCOOD main's ``IntermediateFusionDataset`` (``processed_lidar``, ``record_len``,
``label_dict``, ``object_bbx_center``, ``object_bbx_mask``, ``object_ids``,
``anchor_box``, ``pairwise_t_matrix`` [B, max_cav, max_cav, 4, 4], ``prior_encoding``
[B, max_cav, 3] = (velocity 0, time delay 0, infrastructure flag), and
``spatial_correction_matrix`` [B, max_cav, 4, 4] identity), on opencoodx as on main.
The pre-processor, post-processor (anchors, targets, ``post_process``),
``merge_features_to_dict``, ``collate_batch_test`` and ``post_process`` are OpenCOOD's.

Simplified against the public loaders: no pose noise (``noise_setting``), no single-side
labels (``vehicle-side/label/lidar``, ``label_world_backup``), no keypoint selection or
knowledge-distillation outputs, no time delay from the DAIR timestamps.
"""

from __future__ import annotations

import os
from collections import OrderedDict
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import Dataset

from revqom_plugin.formats.dair import (
    DATA_INFO,
    FRAME_KEYS,
    INFRA_ID,
    INFRA_LIDAR_TO_WORLD,
    INTENSITY_SCALE,
    VEHICLE_ID,
    VEHICLE_LIDAR_TO_NOVATEL,
    VEHICLE_NOVATEL_TO_WORLD,
    DairFormatError,
    frame_id,
    infra_lidar_to_world,
    label_limits,
    load_split,
    matrix_to_pose,
    read_dair_pcd,
    read_json,
    vehicle_lidar_to_world,
)
from revqom_plugin.opencood.shims import apply_compat_shims

apply_compat_shims()

import opencood.data_utils.post_processor as _post_processor  # noqa: E402
from opencood.data_utils.datasets.intermediate_fusion_dataset import (  # noqa: E402
    IntermediateFusionDataset,
)
from opencood.data_utils.pre_processor import build_preprocessor  # noqa: E402
from opencood.utils import box_utils  # noqa: E402
from opencood.utils.pcd_utils import (  # noqa: E402
    mask_ego_points,
    mask_points_by_range,
    shuffle_points,
)

__all__ = [
    "DairFormatError",
    "IntermediateFusionDatasetDAIR",
    "snap_anchor_grid",
    "world_boxes_to_frame",
]


def world_boxes_to_frame(objects: Any, world_to_frame: np.ndarray, label_range: Sequence[float],
                         order: str = "hwl", types: Sequence[str] | None = None,
                         path: str | os.PathLike[str] = "<label>") -> tuple[np.ndarray, list[int]]:
    """Boxes [n, 7] in a sensor frame from cooperative world-frame labels, and their ids.

    Each object's ``world_8_points`` are moved by ``world_to_frame`` (4 x 4) and turned
    into ``(x, y, z, <order>, yaw)`` by OpenCOOD's ``corner_to_center``; a box is kept when
    all 8 of its corners lie in ``label_range`` (z limits widened by
    ``LABEL_Z_MARGIN``). ``types``, if given, keeps only those ``type`` values. Ids
    are the objects' positions in ``objects``.
    """
    if not isinstance(objects, list):
        raise DairFormatError(f"{path}: a cooperative label file must hold a JSON list of objects")
    wanted = None if types is None else {str(t) for t in types}
    corners, ids = [], []
    for index, obj in enumerate(objects):
        if not isinstance(obj, Mapping) or "world_8_points" not in obj:
            raise DairFormatError(f"{path}: object {index} has no 'world_8_points'")
        if wanted is not None and str(obj.get("type")) not in wanted:
            continue
        try:
            points = np.asarray(obj["world_8_points"], dtype=np.float64).reshape(8, 3)
        except (TypeError, ValueError) as error:
            raise DairFormatError(f"{path}: object {index}: world_8_points must be 8 x 3: {error}") from error
        if not np.all(np.isfinite(points)):
            raise DairFormatError(f"{path}: object {index}: non-finite world_8_points")
        corners.append(points)
        ids.append(index)
    if not corners:
        return np.zeros((0, 7)), []
    world = np.stack(corners)  # [n, 8, 3]
    local = world @ world_to_frame[:3, :3].T + world_to_frame[:3, 3]
    limits = label_limits(label_range)
    inside = np.all((local >= limits[:3]) & (local <= limits[3:]), axis=(1, 2))
    if not np.any(inside):
        return np.zeros((0, 7)), []
    boxes = box_utils.corner_to_center(local[inside], order=order)
    return boxes, [i for i, keep in zip(ids, inside) if keep]


def snap_anchor_grid(params: dict) -> dict[str, tuple[int, int]]:
    """Fix ``postprocess.anchor_args`` W/H/D truncated by float error; {key: (old, new)}.

    OpenCOOD's ``load_point_pillar_params`` (opencoodx and main) sets
    ``W = int(range_x / voxel_x)``: for DAIR's x range of 201.6 m at 0.4 m that is
    ``int(503.99999999999994) = 503``, while the pillar grid (``grid_size``, rounded) and
    so the model's output are 504 wide, and the labels would not match the output
    (Where2comm's parser uses ``ceil`` for this reason). Where the quotient is within
    1e-6 of an integer n and the value is n - 1, it is set to n, in place. Nothing else
    is touched.
    """
    changed: dict[str, tuple[int, int]] = {}
    try:
        anchor = params["postprocess"]["anchor_args"]
        lidar_range = params["preprocess"]["cav_lidar_range"]
        voxel = params["preprocess"]["args"]["voxel_size"]
    except (KeyError, TypeError):
        return changed
    for key, axis in (("W", 0), ("H", 1), ("D", 2)):
        if key not in anchor:
            continue
        cells = (float(lidar_range[axis + 3]) - float(lidar_range[axis])) / float(voxel[axis])
        nearest = int(round(cells))
        if abs(cells - nearest) < 1e-6 and int(anchor[key]) == nearest - 1:
            changed[key] = (int(anchor[key]), nearest)
            anchor[key] = nearest
    return changed


# --------------------------------------------------------------------------------------
# the dataset
# --------------------------------------------------------------------------------------


class IntermediateFusionDatasetDAIR(IntermediateFusionDataset):
    """DAIR-V2X-C intermediate fusion: vehicle (ego, agent 0) + infrastructure (agent 1).

    See the module docstring for the hypes keys and files. ``BaseDataset.__init__`` (the
    OPV2V folder scan) is not run; everything else of OpenCOOD's
    ``IntermediateFusionDataset`` that does not depend on the OPV2V layout is reused.
    """

    def __init__(self, params: dict, visualize: bool, train: bool = True) -> None:
        Dataset.__init__(self)
        self.params = params
        self.visualize = visualize
        self.train = train

        fusion_args = params.get("fusion", {}).get("args")
        fusion_args = fusion_args if isinstance(fusion_args, Mapping) else {}
        self.proj_first = bool(fusion_args.get("proj_first", True))
        self.cur_ego_pose_flag = True  # OpenCOOD main's attribute; DAIR has no delay here
        self.clip_pc = bool(fusion_args.get("clip_pc", False))
        self.intensity_scale = float(fusion_args.get("intensity_scale", INTENSITY_SCALE))
        types = fusion_args.get("label_types")
        self.label_types = None if types is None else [str(t) for t in types]

        self.max_cav = int((params.get("train_params") or {}).get("max_cav", 2))
        if self.max_cav < 2:
            raise ValueError(f"train_params.max_cav is {self.max_cav}; DAIR-V2X-C has 2 agents")

        self.data_augmentor = None
        if "data_augment" in params:  # unused by intermediate fusion, kept for parity
            from opencood.data_utils.augmentor.data_augmentor import DataAugmentor

            self.data_augmentor = DataAugmentor(params["data_augment"], train)
        snap_anchor_grid(params)
        self.pre_processor = build_preprocessor(params["preprocess"], train)
        self.post_processor = _post_processor.build_postprocessor(params["postprocess"], train)

        split_key = "root_dir" if train else "validate_dir"
        for key in ("data_dir", split_key):
            if key not in params:
                raise ValueError(f"hypes key {key!r} is missing: data_dir = the DAIR-V2X-C root, "
                                 "root_dir / validate_dir = the train / val split json files")
        self.root_dir = Path(params["data_dir"])
        self.split_path = Path(params[split_key])
        if self.split_path.is_dir():
            raise ValueError(f"{split_key} = {self.split_path} is a folder; for DAIR-V2X it must be "
                             "a split json file (a list of vehicle frame ids)")
        self.frame_ids = load_split(self.split_path, train)

        info_path = self.root_dir / DATA_INFO
        info = read_json(info_path, "cooperative data_info")
        if not isinstance(info, list):
            raise DairFormatError(f"{info_path} must hold a list of frame pairs")
        self.co_data: OrderedDict[str, dict] = OrderedDict()
        for n, frame in enumerate(info):
            missing = [k for k in FRAME_KEYS if not isinstance(frame, Mapping) or k not in frame]
            if missing:
                raise DairFormatError(f"{info_path}: entry {n} lacks {missing}")
            self.co_data[frame_id(frame["vehicle_pointcloud_path"])] = dict(frame)
        unknown = [f for f in self.frame_ids if f not in self.co_data]
        if unknown:
            raise DairFormatError(f"{len(unknown)} frame ids of {self.split_path} are not in {info_path} "
                                  f"(first: {unknown[:5]})")

    def __len__(self) -> int:
        return len(self.frame_ids)

    # ---------------------------------------------------------------- raw data

    def cooperative_labels(self, idx: int) -> tuple[Path, list]:
        """Path and objects (world frame, as written) of frame ``idx``'s cooperative label file."""
        path = self.root_dir / self.co_data[self.frame_ids[idx]]["cooperative_label_path"]
        return path, read_json(path, "cooperative label")

    def retrieve_base_data(self, idx: int) -> OrderedDict:
        """Raw data of frame ``idx``: ``{0: vehicle, 1: infrastructure}``.

        Each agent: ``ego``, ``time_delay`` (0), ``lidar_np`` [N, 4] in its own sensor
        frame, ``params`` with ``lidar_to_world`` (4 x 4), ``lidar_pose`` (OpenCOOD
        6-dof pose of it), ``transformation_matrix`` (agent -> ego), ``ego_speed`` (0),
        ``spatial_correction_matrix`` (identity), ``frame_id``; the vehicle's also
        ``vehicles`` (the cooperative world-frame objects) and ``label_path``.
        """
        veh_id = self.frame_ids[idx]
        frame = self.co_data[veh_id]
        inf_id = frame_id(frame["infrastructure_pointcloud_path"])
        root = self.root_dir

        l2n_path = root / VEHICLE_LIDAR_TO_NOVATEL.format(veh_id)
        n2w_path = root / VEHICLE_NOVATEL_TO_WORLD.format(veh_id)
        veh_to_world = vehicle_lidar_to_world(read_json(l2n_path, "vehicle lidar_to_novatel calib"),
                                              read_json(n2w_path, "vehicle novatel_to_world calib"),
                                              (l2n_path, n2w_path))
        inf_path = root / INFRA_LIDAR_TO_WORLD.format(inf_id)
        inf_to_world = infra_lidar_to_world(read_json(inf_path, "infrastructure virtuallidar_to_world calib"),
                                            frame.get("system_error_offset"), inf_path)
        label_path, objects = self.cooperative_labels(idx)

        veh_points = read_dair_pcd(root / frame["vehicle_pointcloud_path"], self.intensity_scale)
        if self.clip_pc:
            veh_points = veh_points[veh_points[:, 0] > 0]
        inf_points = read_dair_pcd(root / frame["infrastructure_pointcloud_path"], self.intensity_scale)

        world_to_ego = np.linalg.inv(veh_to_world)
        data = OrderedDict()
        for agent, to_world, points, agent_frame in ((VEHICLE_ID, veh_to_world, veh_points, veh_id),
                                                      (INFRA_ID, inf_to_world, inf_points, inf_id)):
            data[agent] = OrderedDict(
                ego=agent == VEHICLE_ID,
                time_delay=0.0,
                lidar_np=points,
                params=OrderedDict(
                    lidar_to_world=to_world,
                    lidar_pose=matrix_to_pose(to_world),
                    transformation_matrix=world_to_ego @ to_world,
                    ego_speed=0.0,
                    spatial_correction_matrix=np.eye(4),
                    frame_id=agent_frame,
                    vehicles=objects if agent == VEHICLE_ID else [],
                ),
            )
        data[VEHICLE_ID]["params"]["label_path"] = str(label_path)
        return data

    # ---------------------------------------------------------------- labels

    def generate_object_center_dair(self, ego_params: Mapping) -> tuple[np.ndarray, np.ndarray, list[int]]:
        """``(object_bbx_center [max_num, 7], mask [max_num], object_ids)`` in the ego frame."""
        post = self.params["postprocess"]
        boxes, ids = world_boxes_to_frame(
            ego_params["vehicles"], np.linalg.inv(ego_params["lidar_to_world"]),
            post["anchor_args"]["cav_lidar_range"], post.get("order", "hwl"), self.label_types,
            ego_params.get("label_path", "<label>"))
        max_num = int(post["max_num"])
        if len(boxes) > max_num:
            raise ValueError(f"{ego_params.get('label_path')}: {len(boxes)} boxes in range exceed "
                             f"postprocess.max_num = {max_num}; raise max_num")
        center = np.zeros((max_num, 7))
        mask = np.zeros(max_num)
        center[: len(boxes)] = boxes
        mask[: len(boxes)] = 1
        return center, mask, ids

    # ---------------------------------------------------------------- per agent

    def get_item_single_car(self, selected_cav_base: Mapping, ego_pose: Any = None) -> dict:
        """Voxelise one agent's points (moved into the ego frame first when ``proj_first``).

        ``ego_pose`` is unused (the agent -> ego matrix comes from the calib chains); it is
        kept for the signature of OpenCOOD's method.
        """
        to_ego = selected_cav_base["params"]["transformation_matrix"]
        lidar = shuffle_points(selected_cav_base["lidar_np"])
        lidar = mask_ego_points(lidar)
        projected = lidar.copy()
        projected[:, :3] = lidar[:, :3] @ to_ego[:3, :3].T.astype(np.float32) + to_ego[:3, 3].astype(np.float32)
        if self.proj_first:
            lidar = projected
        lidar_range = self.params["preprocess"]["cav_lidar_range"]
        lidar = mask_points_by_range(lidar, lidar_range)
        return {
            "processed_features": self.pre_processor.preprocess(lidar),
            "projected_lidar": mask_points_by_range(projected, lidar_range),
            "velocity": 0.0,
        }

    def get_pairwise_transformation(self, base_data_dict: Mapping, max_cav: int) -> np.ndarray:
        """[max_cav, max_cav, 4, 4]: identity with ``proj_first``, else ``T[i, j]`` = i -> j.

        Padded entries are identity.
        """
        pairwise = np.tile(np.eye(4), (max_cav, max_cav, 1, 1))
        if not self.proj_first:
            to_world = [cav["params"]["lidar_to_world"] for cav in base_data_dict.values()]
            for i, t_i in enumerate(to_world):
                for j, t_j in enumerate(to_world):
                    if i != j:
                        pairwise[i, j] = np.linalg.inv(t_j) @ t_i
        return pairwise

    # ---------------------------------------------------------------- items

    def __getitem__(self, idx: int) -> OrderedDict:
        base = self.retrieve_base_data(idx)
        ego_params = base[VEHICLE_ID]["params"]
        object_bbx_center, mask, object_ids = self.generate_object_center_dair(ego_params)

        processed, projected = [], []
        for cav in base.values():
            item = self.get_item_single_car(cav, ego_params["lidar_pose"])
            processed.append(item["processed_features"])
            projected.append(item["projected_lidar"])
        cav_num = len(processed)
        if cav_num > self.max_cav:  # pragma: no cover - max_cav >= 2 is checked
            raise ValueError(f"{cav_num} agents exceed max_cav = {self.max_cav}")

        anchor_box = self.post_processor.generate_anchor_box()
        label_dict = self.post_processor.generate_label(gt_box_center=object_bbx_center,
                                                        anchors=anchor_box, mask=mask)
        pad = self.max_cav - cav_num
        infra = [0.0 if agent == VEHICLE_ID else 1.0 for agent in base] + [0.0] * pad
        ego = {
            "object_bbx_center": object_bbx_center,
            "object_bbx_mask": mask,
            "object_ids": object_ids,
            "anchor_box": anchor_box,
            "processed_lidar": self.merge_features_to_dict(processed),
            "label_dict": label_dict,
            "cav_num": cav_num,
            "pairwise_t_matrix": self.get_pairwise_transformation(base, self.max_cav),
            "velocity": [0.0] * self.max_cav,
            "time_delay": [float(cav["time_delay"]) for cav in base.values()] + [0.0] * pad,
            "infra": infra,
            "spatial_correction_matrix": np.tile(np.eye(4), (self.max_cav, 1, 1)),
            "frame_id": ego_params["frame_id"],
        }
        if self.visualize:
            ego["origin_lidar"] = np.vstack(projected)
        return OrderedDict(ego=ego)

    # ---------------------------------------------------------------- batches

    def collate_batch_train(self, batch: list) -> dict:
        """OpenCOOD's intermediate-fusion collate, plus ``prior_encoding`` and
        ``spatial_correction_matrix`` where the installed OpenCOOD (opencoodx) omits them."""
        output = super().collate_batch_train(batch)
        ego = output["ego"]
        items = [b["ego"] for b in batch]
        if "prior_encoding" not in ego:
            prior = [np.stack([it["velocity"], it["time_delay"], it["infra"]], axis=-1) for it in items]
            ego["prior_encoding"] = torch.from_numpy(np.array(prior)).float()
        if "spatial_correction_matrix" not in ego:
            ego["spatial_correction_matrix"] = torch.from_numpy(
                np.array([it["spatial_correction_matrix"] for it in items]))
        return output
