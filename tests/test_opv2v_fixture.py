"""The tiny OPV2V fixture read by OpenCOOD's own dataset, and one training step on it."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch

pytest.importorskip("opencood")
pytest.importorskip("open3d")

from revqom_plugin.opencood.shims import apply_compat_shims  # noqa: E402
from revqom_plugin.opencood.stack import create_opencood_loss, create_opencood_model  # noqa: E402

from support.opv2v import tiny_hypes, write_tiny_opv2v  # noqa: E402

CAVS = 2
FRAMES = 3
MARGIN = 0.1  # metres added to every half extent; the points carry ~1 cm noise


@pytest.fixture(scope="module")
def root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    apply_compat_shims()
    root = tmp_path_factory.mktemp("opv2v")
    write_tiny_opv2v(root, "train", scenarios=1, frames=FRAMES, cavs=CAVS, seed=0)
    write_tiny_opv2v(root, "validate", scenarios=1, frames=2, cavs=CAVS, seed=0)
    return root


@pytest.fixture(scope="module")
def batch_and_dataset(root: Path) -> tuple[dict, object]:
    from opencood.data_utils.datasets import build_dataset

    np.random.seed(0)  # OpenCOOD shuffles points with the global numpy RNG
    dataset = build_dataset(tiny_hypes("point_pillar_intermediate", root), visualize=False, train=True)
    loader = torch.utils.data.DataLoader(dataset, batch_size=2, shuffle=False, num_workers=0,
                                         collate_fn=dataset.collate_batch_train)
    return next(iter(loader)), dataset


def _scans(split_dir: Path):
    for yaml_file in sorted(split_dir.glob("*/*/*.yaml")):
        yield yaml_file, yaml_file.with_suffix(".pcd"), yaml_file.with_name(
            yaml_file.stem + "_object_ids.npy")


def test_layout(root: Path) -> None:
    for split, frames in (("train", FRAMES), ("validate", 2)):
        scenarios = sorted(p for p in (root / split).iterdir())
        assert len(scenarios) == 1 and scenarios[0].is_dir()
        cavs = sorted(p.name for p in scenarios[0].iterdir())
        assert len(cavs) == CAVS
        for cav in cavs:
            stamps = sorted(p.stem for p in (scenarios[0] / cav).glob("*.yaml"))
            assert len(stamps) == frames and all(len(s) == 6 and s.isdigit() for s in stamps)
            assert all((scenarios[0] / cav / f"{s}.pcd").is_file() for s in stamps)


def test_deterministic_per_seed(tmp_path: Path, root: Path) -> None:
    again = write_tiny_opv2v(tmp_path, "train", scenarios=1, frames=FRAMES, cavs=CAVS, seed=0)
    other = write_tiny_opv2v(tmp_path / "other", "train", scenarios=1, frames=FRAMES, cavs=CAVS, seed=1)
    for (ya, pa, ia), (yb, pb, ib) in zip(_scans(root / "train"), _scans(again), strict=True):
        assert ya.read_bytes() == yb.read_bytes() and pa.read_bytes() == pb.read_bytes()
        assert np.array_equal(np.load(ia), np.load(ib))
    assert next(_scans(other))[0].read_bytes() != next(_scans(again))[0].read_bytes()


def test_scene_contents(root: Path) -> None:
    from opencood.hypes_yaml.yaml_utils import load_yaml
    from opencood.utils.pcd_utils import pcd_to_np

    for yaml_file, pcd_file, ids_file in _scans(root / "train"):
        params = load_yaml(str(yaml_file))
        cav_id = int(yaml_file.parent.name)
        assert cav_id not in params["vehicles"]
        cars = [v for v in params["vehicles"] if v not in (1000, 1001)]
        assert 6 <= len(cars) <= 12
        assert len(params["lidar_pose"]) == 6 and len(params["true_ego_pos"]) == 6
        assert isinstance(params["ego_speed"], float)
        points, ids = pcd_to_np(str(pcd_file)), np.load(ids_file)
        assert points.shape[1] == 4 and len(points) == len(ids)
        assert 1500 <= len(points) <= 6000
        assert np.all((points[:, 3] >= 0) & (points[:, 3] <= 1))
    # cars move between timestamps
    first, last = sorted((root / "train").glob("*/1000/*.yaml"))[::FRAMES - 1]
    a, b = load_yaml(str(first))["vehicles"], load_yaml(str(last))["vehicles"]
    moved = [np.linalg.norm(np.subtract(a[i]["location"], b[i]["location"])) for i in a]
    assert max(moved) > 0.2 and max(moved) < 3.0


def test_points_lie_in_their_boxes(root: Path) -> None:
    """Per car, >= 95 % of its points fall in its box, using OpenCOOD's own transforms."""
    from opencood.hypes_yaml.yaml_utils import load_yaml
    from opencood.utils import box_utils
    from opencood.utils.pcd_utils import pcd_to_np
    from opencood.utils.transformation_utils import x1_to_x2

    cars_seen = set()
    for yaml_file, pcd_file, ids_file in _scans(root / "train"):
        params = load_yaml(str(yaml_file))
        points, ids = pcd_to_np(str(pcd_file))[:, :3], np.load(ids_file)
        lidar_pose = params["lidar_pose"]
        for obj_id, obj in params["vehicles"].items():
            mine = points[ids == obj_id]
            if len(mine) == 0:
                continue
            cars_seen.add(obj_id)
            # object frame -> this sensor's frame, exactly as OpenCOOD projects GT boxes
            pose = [*(np.add(obj["location"], obj["center"])), *obj["angle"]]
            to_lidar = x1_to_x2(pose, lidar_pose)
            corners = box_utils.create_bbx(np.add(obj["extent"], MARGIN))
            corners = (to_lidar @ np.c_[corners, np.ones(8)].T).T[:, :3]
            inside = box_utils.get_points_in_rotated_box_3d(mine, corners)
            assert len(inside) >= 0.95 * len(mine), (yaml_file, obj_id, len(inside), len(mine))
            # and the box OpenCOOD itself derives (x, y, z, h, w, l, yaw) agrees
            out: dict = {}
            box_utils.project_world_objects({obj_id: obj}, out, lidar_pose, [-1e4] * 3 + [1e4] * 3, "hwl")
            center = out[obj_id][0]
            np.testing.assert_allclose(center[:3], corners.mean(0), atol=1e-6)
            np.testing.assert_allclose(center[[5, 4, 3]], 2 * np.asarray(obj["extent"]), atol=1e-6)
        ground = points[ids == -1]
        assert len(ground) > 500 and np.all(np.abs(ground[:, 2] + 1.9) < 0.15)
    assert len(cars_seen) >= 8


def _expected_gt_ids(root: Path, stamp: str, lidar_range: list[float]) -> set[int]:
    """Ids whose 8 corners are inside the ego's range, computed without OpenCOOD."""
    import yaml

    scenario = next((root / "train").iterdir())
    files = sorted(scenario.glob(f"*/{stamp}.yaml"))
    ego = yaml.safe_load(files[0].read_text())
    ex, ey, _, _, eyaw, _ = ego["lidar_pose"]
    ez = ego["lidar_pose"][2]
    c, s = math.cos(math.radians(eyaw)), math.sin(math.radians(eyaw))
    ids = set()
    for f in files:
        for obj_id, obj in yaml.safe_load(f.read_text())["vehicles"].items():
            yaw = math.radians(obj["angle"][1])
            hx, hy, hz = obj["extent"]
            ok = True
            for sx in (-1, 1):
                for sy in (-1, 1):
                    for sz in (-1, 1):
                        wx = obj["location"][0] + sx * hx * math.cos(yaw) - sy * hy * math.sin(yaw)
                        wy = obj["location"][1] + sx * hx * math.sin(yaw) + sy * hy * math.cos(yaw)
                        wz = obj["location"][2] + obj["center"][2] + sz * hz
                        x, y = c * (wx - ex) + s * (wy - ey), -s * (wx - ex) + c * (wy - ey)
                        z = wz - ez
                        ok &= (lidar_range[0] <= x <= lidar_range[3] and lidar_range[1] <= y
                               <= lidar_range[4] and lidar_range[2] <= z <= lidar_range[5])
            if ok:
                ids.add(obj_id)
    return ids


def test_intermediate_fusion_batch(root: Path, batch_and_dataset: tuple[dict, object]) -> None:
    batch, dataset = batch_and_dataset
    ego = batch["ego"]
    assert len(dataset) == FRAMES
    assert ego["record_len"].tolist() == [CAVS, CAVS]
    lidar_range = dataset.params["preprocess"]["cav_lidar_range"]
    for i, stamp in enumerate(["000068", "000070"]):
        expected = _expected_gt_ids(root, stamp, lidar_range)
        mask = ego["object_bbx_mask"][i]
        assert int(mask.sum()) == len(expected) >= 6
        assert torch.all(ego["object_bbx_center"][i][mask == 1].abs().sum(1) > 0)
        assert torch.all(ego["object_bbx_center"][i][mask == 0] == 0)
    assert set(ego["object_ids"]) == _expected_gt_ids(root, "000068", lidar_range)
    lidar = ego["processed_lidar"]
    n_voxels = lidar["voxel_features"].shape[0]
    assert n_voxels > 1000 and lidar["voxel_features"].shape[1:] == (16, 4)
    assert lidar["voxel_coords"].shape == (n_voxels, 4) and lidar["voxel_num_points"].shape == (n_voxels,)
    # batch index 0..sum(record_len)-1 in the first coordinate: one scan per CAV
    assert sorted(lidar["voxel_coords"][:, 0].unique().tolist()) == list(range(2 * CAVS))
    assert int(ego["label_dict"]["pos_equal_one"].sum()) > 10
    assert ego["label_dict"]["pos_equal_one"].shape == (2, 64, 64, 2)


@pytest.mark.parametrize("core_method", ["point_pillar_intermediate", "point_pillar_fcooper",
                                         "point_pillar_v2vnet"])
def test_one_training_step(root: Path, batch_and_dataset: tuple[dict, object], core_method: str) -> None:
    batch, _ = batch_and_dataset
    hypes = tiny_hypes(core_method, root)
    model = create_opencood_model(hypes)
    criterion = create_opencood_loss(hypes)
    ego = dict(batch["ego"])
    stride = hypes["postprocess"]["anchor_args"]["feature_stride"]
    if stride != 2:  # labels are sized by the config's feature stride: rebuild them
        from opencood.data_utils.datasets import build_dataset

        np.random.seed(0)
        dataset = build_dataset(hypes, visualize=False, train=True)
        ego = dataset.collate_batch_train([dataset[0], dataset[1]])["ego"]
    model.train()
    out = model(ego)
    side = 128 // stride
    assert out["psm"].shape == (2, 2, side, side) and out["rm"].shape == (2, 14, side, side)
    loss = criterion(out, ego["label_dict"])
    assert torch.isfinite(loss) and loss.item() > 0
    loss.backward()
    grads = [p.grad for p in model.parameters() if p.requires_grad]
    assert all(g is not None for g in grads) and any(g.abs().sum() > 0 for g in grads)
