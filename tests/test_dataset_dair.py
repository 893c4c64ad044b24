"""IntermediateFusionDatasetDAIR on a tiny DAIR-V2X-C folder, through OpenCOOD's build_dataset."""

from __future__ import annotations

import copy
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

pytest.importorskip("opencood")
pytest.importorskip("open3d")

from revqom_plugin.opencood.shims import apply_compat_shims
from revqom_plugin.opencood.stack import create_opencood_loss  # noqa: E402

apply_compat_shims()

# bound before registration on purpose: OpenCOOD's train.py binds it at import time too

from revqom_plugin.opencood.builder import build_model  # noqa: E402
from revqom_plugin.opencood.datasets import build_dataset, resolve_dataset  # noqa: E402
from revqom_plugin.opencood.hypes import load_hypes  # noqa: E402

from revqom_plugin.formats.dair import write_pcd  # noqa: E402
from support.dair import tiny_dair_hypes, write_tiny_dair  # noqa: E402

FRAMES = 3
MARGIN = 0.1  # metres added to every box size; the points carry ~1 cm noise
REPO = Path(__file__).resolve().parents[1]
REVQOM_BLOCK = {"channel_reduction_ratio": 16, "codebook_size": 64, "num_stages": 3,
                "ema_alpha": 0.8, "beta_commit": 0.05, "lambda_ortho": 0.0001}


@pytest.fixture(scope="module")
def origins() -> dict[str, str]:
    found = {"IntermediateFusionDatasetDAIR": resolve_dataset("IntermediateFusionDatasetDAIR")}
    if found["IntermediateFusionDatasetDAIR"] == "installed":  # pragma: no cover - a DAIR fork
        pytest.skip("the installed OpenCOOD has its own IntermediateFusionDatasetDAIR")
    return found


@pytest.fixture(scope="module")
def root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_tiny_dair(tmp_path_factory.mktemp("dair"), frames=FRAMES, seed=0)


@pytest.fixture(scope="module")
def truth(root: Path) -> dict:
    return json.loads((root / "fixture_truth.json").read_text())


@pytest.fixture(scope="module")
def dataset(root: Path, origins: dict[str, str]):
    np.random.seed(0)  # OpenCOOD shuffles points with the global numpy RNG
    return build_dataset(tiny_dair_hypes(root), visualize=False, train=True)


@pytest.fixture(scope="module")
def batch(dataset) -> dict:
    np.random.seed(0)
    loader = torch.utils.data.DataLoader(dataset, batch_size=2, shuffle=False, num_workers=0,
                                         collate_fn=dataset.collate_batch_train)
    return next(iter(loader))


# ------------------------------------------------------------------ registration


def test_resolution(origins: dict[str, str]) -> None:
    from revqom_plugin.opencood.datasets.intermediate_fusion_dataset_dair import IntermediateFusionDatasetDAIR

    assert origins == {"IntermediateFusionDatasetDAIR": "revqom_plugin"}  # opencoodx has no DAIR loader
    assert resolve_dataset("IntermediateFusionDataset") == "installed"
    assert resolve_dataset("NoSuchDataset") == "unknown"
    with pytest.raises(AssertionError, match="NoSuchDataset is not found"):
        build_dataset({"fusion": {"core_method": "NoSuchDataset"}})
    assert IntermediateFusionDatasetDAIR.__module__.startswith("revqom_plugin")


# ------------------------------------------------------------------ geometry


def test_poses_from_calib_chains(dataset, truth: dict) -> None:
    from opencood.utils.transformation_utils import x_to_world

    for idx, frame_id in enumerate(dataset.frame_ids):
        base = dataset.retrieve_base_data(idx)
        veh, inf = base[0]["params"], base[1]["params"]
        assert base[0]["ego"] and not base[1]["ego"]
        np.testing.assert_allclose(veh["lidar_to_world"], truth[frame_id]["vehicle_lidar_to_world"], atol=1e-6)
        np.testing.assert_allclose(inf["lidar_to_world"], truth[frame_id]["infrastructure_lidar_to_world"], atol=1e-6)
        assert inf["frame_id"] == truth[frame_id]["infrastructure_frame"]
        for params in (veh, inf):  # the 6-dof pose is OpenCOOD's convention of the same matrix
            np.testing.assert_allclose(x_to_world(params["lidar_pose"]), params["lidar_to_world"], atol=1e-6)
        np.testing.assert_allclose(veh["transformation_matrix"], np.eye(4), atol=1e-9)


def _fraction_inside(dataset) -> tuple[float, dict, set]:
    """Min over (agent, car) of the share of that car's points inside its box, in the ego frame."""
    from opencood.utils import box_utils

    order = dataset.params["postprocess"]["order"]
    worst, infra_cars, labelled = 1.0, {}, set()
    for idx in range(len(dataset)):
        base = dataset.retrieve_base_data(idx)
        centers, mask, ids = dataset.generate_object_center_dair(base[0]["params"])
        labelled |= {(idx, i) for i in ids}
        boxes = centers[mask == 1].copy()
        boxes[:, 3:6] += MARGIN
        corners = box_utils.boxes_to_corners_3d(boxes, order)
        root = dataset.root_dir
        frame = dataset.co_data[dataset.frame_ids[idx]]
        for agent, key in ((0, "vehicle_pointcloud_path"), (1, "infrastructure_pointcloud_path")):
            point_ids = np.load(root / frame[key].replace(".pcd", "_object_ids.npy"))
            lidar = base[agent]["lidar_np"]
            assert len(lidar) == len(point_ids)
            to_ego = base[agent]["params"]["transformation_matrix"]
            xyz = lidar[:, :3].astype(np.float64) @ to_ego[:3, :3].T + to_ego[:3, 3]
            for k, obj in enumerate(ids):
                mine = xyz[point_ids == obj]
                if len(mine) < 20:
                    continue
                inside = len(box_utils.get_points_in_rotated_box_3d(mine, corners[k]))
                worst = min(worst, inside / len(mine))
                if agent == 1:
                    infra_cars[(idx, obj)] = len(mine)
    return worst, infra_cars, labelled


def test_points_lie_in_their_boxes(dataset, truth: dict) -> None:
    worst, infra_cars, labelled = _fraction_inside(dataset)
    assert worst >= 0.95
    assert len(infra_cars) >= 8  # the infrastructure's points are checked too
    expected = {(i, obj) for i, f in enumerate(dataset.frame_ids) for obj in truth[f]["in_range_ids"]}
    assert labelled == expected  # the car beyond the range is left out, every other one kept


def _corrupt(root: Path, tmp: Path, what: str) -> Path:
    bad = tmp / what
    shutil.copytree(root, bad)

    def invert(path: Path, nested: bool) -> None:
        data = json.loads(path.read_text())
        block = data["transform"] if nested else data
        matrix = np.eye(4)
        matrix[:3, :3] = block["rotation"]
        matrix[:3, 3] = np.asarray(block["translation"]).reshape(3)
        inv = np.linalg.inv(matrix)
        block["rotation"], block["translation"] = inv[:3, :3].tolist(), inv[:3, 3:4].tolist()
        path.write_text(json.dumps(data))

    if what == "no_offset":
        info_path = bad / "cooperative" / "data_info.json"
        info = json.loads(info_path.read_text())
        for entry in info:
            entry["system_error_offset"] = ""
        info_path.write_text(json.dumps(info))
        return bad
    folder, nested = {"lidar_to_novatel": ("vehicle-side/calib/lidar_to_novatel", True),
                      "novatel_to_world": ("vehicle-side/calib/novatel_to_world", False),
                      "virtuallidar_to_world": ("infrastructure-side/calib/virtuallidar_to_world", False)}[what]
    for path in (bad / folder).glob("*.json"):
        invert(path, nested)
    return bad


@pytest.mark.parametrize("what", ["lidar_to_novatel", "novatel_to_world", "virtuallidar_to_world", "no_offset"])
def test_a_wrong_calib_breaks_the_check(root: Path, truth: dict, tmp_path: Path, what: str) -> None:
    dataset = build_dataset(tiny_dair_hypes(_corrupt(root, tmp_path, what)), visualize=False, train=True)
    worst, _, labelled = _fraction_inside(dataset)
    expected = {(i, obj) for i, f in enumerate(dataset.frame_ids) for obj in truth[f]["in_range_ids"]}
    assert worst < 0.95 or labelled != expected


# ------------------------------------------------------------------ batches


def test_train_batch(batch: dict, dataset, truth: dict) -> None:
    ego = batch["ego"]
    assert ego["record_len"].tolist() == [2, 2]
    for i, frame_id in enumerate(dataset.frame_ids[:2]):
        mask = ego["object_bbx_mask"][i]
        assert int(mask.sum()) == len(truth[frame_id]["in_range_ids"]) >= 6
        assert torch.all(ego["object_bbx_center"][i][mask == 1].abs().sum(1) > 0)
        assert torch.all(ego["object_bbx_center"][i][mask == 0] == 0)
    assert sorted(ego["object_ids"]) == truth[dataset.frame_ids[0]]["in_range_ids"]
    lidar = ego["processed_lidar"]
    assert lidar["voxel_features"].shape[1:] == (16, 4) and lidar["voxel_features"].shape[0] > 1000
    assert sorted(lidar["voxel_coords"][:, 0].unique().tolist()) == [0, 1, 2, 3]  # one scan per agent
    # intensities were scaled from DAIR's 0..255
    assert 0.0 <= float(lidar["voxel_features"][..., 3].max()) <= 1.0
    assert ego["label_dict"]["pos_equal_one"].shape == (2, 32, 64, 2)
    assert int(ego["label_dict"]["pos_equal_one"].sum()) > 10
    prior = ego["prior_encoding"]
    assert prior.shape == (2, 2, 3) and prior.dtype == torch.float32
    assert prior.tolist() == [[[0.0, 0.0, 0.0], [0.0, 0.0, 1.0]]] * 2
    assert ego["spatial_correction_matrix"].shape == (2, 2, 4, 4)
    assert torch.equal(ego["spatial_correction_matrix"], torch.eye(4, dtype=torch.float64).expand(2, 2, 4, 4))
    assert ego["pairwise_t_matrix"].shape == (2, 2, 2, 4, 4)
    assert torch.equal(ego["pairwise_t_matrix"], torch.eye(4, dtype=torch.float64).expand(2, 2, 2, 4, 4))


def test_validation_split_and_test_collate(root: Path, truth: dict) -> None:
    np.random.seed(0)
    val = build_dataset(tiny_dair_hypes(root), visualize=True, train=False)
    assert val.frame_ids == ["000012"] and len(val) == 1
    out = val.collate_batch_test([val[0]])["ego"]
    assert out["record_len"].tolist() == [2]
    assert int(out["object_bbx_mask"].sum()) == len(truth["000012"]["in_range_ids"])
    assert out["anchor_box"].shape == (32, 64, 2, 7)
    assert torch.equal(out["transformation_matrix"], torch.eye(4))
    assert out["prior_encoding"].shape == (1, 2, 3) and "spatial_correction_matrix" in out
    assert out["origin_lidar"].shape[0] == 1 and out["origin_lidar"].shape[-1] == 4


def test_proj_first_false_pairwise(root: Path, truth: dict) -> None:
    hypes = tiny_dair_hypes(root)
    hypes["fusion"]["args"]["proj_first"] = False
    dataset = build_dataset(hypes, visualize=False, train=True)
    base = dataset.retrieve_base_data(0)
    pairwise = dataset.get_pairwise_transformation(base, dataset.max_cav)
    f = truth["000010"]
    veh, inf = np.array(f["vehicle_lidar_to_world"]), np.array(f["infrastructure_lidar_to_world"])
    np.testing.assert_allclose(pairwise[1, 0], np.linalg.inv(veh) @ inf, atol=1e-6)  # infra -> ego
    np.testing.assert_allclose(pairwise[0, 1], np.linalg.inv(inf) @ veh, atol=1e-6)
    np.testing.assert_allclose(pairwise[0, 0], np.eye(4))
    hypes["fusion"]["args"] = []  # what OpenCOOD's shipped hypes hold: all defaults
    assert build_dataset(hypes, visualize=False, train=True).proj_first is True


# ------------------------------------------------------------------ errors and readers


def test_missing_and_invalid_files(root: Path, tmp_path: Path) -> None:
    from revqom_plugin.opencood.datasets.intermediate_fusion_dataset_dair import DairFormatError

    bad = tmp_path / "bad"
    shutil.copytree(root, bad)
    hypes = tiny_dair_hypes(bad)
    calib = bad / "vehicle-side/calib/novatel_to_world/000010.json"
    calib.unlink()
    dataset = build_dataset(hypes, visualize=False, train=True)
    with pytest.raises(FileNotFoundError, match="novatel_to_world calib not found: .*000010.json"):
        dataset[0]
    (bad / "vehicle-side/velodyne/000011.pcd").write_text("not a point cloud")
    with pytest.raises(DairFormatError, match="no points could be read from .*000011.pcd"):
        dataset[1]
    label = bad / "cooperative/label_world/000011.json"
    label.write_text(json.dumps([{"type": "Car"}]))
    with pytest.raises(DairFormatError, match="000011.json: object 0 has no 'world_8_points'"):
        dataset.generate_object_center_dair(dict(vehicles=[{"type": "Car"}], lidar_to_world=np.eye(4),
                                                 label_path=str(label)))
    (bad / "train.json").write_text(json.dumps(["000010", "999999"]))
    with pytest.raises(DairFormatError, match=r"1 frame ids of .*train.json are not in .*data_info.json.*999999"):
        build_dataset(hypes, visualize=False, train=True)
    (bad / "train.json").write_text("[not json")
    with pytest.raises(DairFormatError, match="split file .*train.json is not valid JSON"):
        build_dataset(hypes, visualize=False, train=True)
    folder_split = copy.deepcopy(hypes)
    folder_split["root_dir"] = str(bad)
    with pytest.raises(ValueError, match="is a folder; for DAIR-V2X it must be a split json file"):
        build_dataset(folder_split, visualize=False, train=True)
    no_data_dir = copy.deepcopy(hypes)
    del no_data_dir["data_dir"]
    with pytest.raises(ValueError, match="'data_dir' is missing"):
        build_dataset(no_data_dir, visualize=False, train=True)


def test_dair_split_data_format(root: Path, tmp_path: Path) -> None:
    """DAIR's own cooperative-split-data.json works as root_dir / validate_dir too."""
    split = tmp_path / "cooperative-split-data.json"
    split.write_text(json.dumps({"batch_split": {}, "cooperative_split": {"train": ["000011"], "val": ["000010"]}}))
    hypes = tiny_dair_hypes(root)
    hypes["root_dir"] = hypes["validate_dir"] = str(split)
    assert build_dataset(hypes, visualize=False, train=True).frame_ids == ["000011"]
    assert build_dataset(hypes, visualize=False, train=False).frame_ids == ["000010"]


def test_pcd_reader(tmp_path: Path) -> None:
    from revqom_plugin.opencood.datasets.intermediate_fusion_dataset_dair import read_dair_pcd

    points = np.array([[1.0, 2.0, 3.0, 128.0], [np.nan, 0.0, 0.0, 5.0], [-4.0, 5.5, -1.0, 255.0]])
    for binary in (True, False):
        path = tmp_path / f"p{binary}.pcd"
        write_pcd(path, points, ascii_data=not binary)
        read = read_dair_pcd(path)
        assert read.dtype == np.float32 and read.shape == (2, 4)  # the NaN row is dropped
        np.testing.assert_allclose(read, points[[0, 2]] * [1, 1, 1, 1 / 256], rtol=1e-5)
        np.testing.assert_allclose(read_dair_pcd(path, intensity_scale=1.0)[:, 3], [128.0, 255.0])
    xyz_only = tmp_path / "xyz.pcd"
    xyz_only.write_text("VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 2\nHEIGHT 1\n"
                        "VIEWPOINT 0 0 0 1 0 0 0\nPOINTS 2\nDATA ascii\n1 2 3\n4 5 6\n")
    read = read_dair_pcd(xyz_only)
    np.testing.assert_allclose(read, [[1, 2, 3, 0], [4, 5, 6, 0]])
    with pytest.raises(FileNotFoundError, match="point cloud not found: .*missing.pcd"):
        read_dair_pcd(tmp_path / "missing.pcd")


# ------------------------------------------------------------------ models


@pytest.mark.parametrize("core_method,compression", [("point_pillar_intermediate", None),
                                                     ("point_pillar_intermediate", "revqom"),
                                                     ("point_pillar_fcooper", "revqom")])
def test_one_training_step(root: Path, batch: dict, core_method: str, compression: str | None) -> None:
    hypes = tiny_dair_hypes(root, core_method)
    if compression:
        hypes["model"]["args"]["compression"] = compression
        hypes["model"]["args"]["revqom"] = dict(REVQOM_BLOCK)
    model = build_model(hypes)
    criterion = create_opencood_loss(hypes)
    model.train()
    out = model(batch["ego"])
    assert out["psm"].shape == (2, 2, 32, 64) and out["rm"].shape == (2, 14, 32, 64)
    if compression:
        assert set(out["revqom_losses"]) >= {"commit", "ortho"}
    loss = criterion(out, batch["ego"]["label_dict"])
    assert torch.isfinite(loss) and loss.item() > 0
    loss.backward()
    grads = [p.grad for p in model.parameters() if p.requires_grad]
    assert all(g is not None for g in grads) and any(g.abs().sum() > 0 for g in grads)


def test_post_process(root: Path, truth: dict) -> None:
    hypes = tiny_dair_hypes(root)
    hypes["postprocess"]["target_args"]["score_threshold"] = 0.999  # an untrained model: keep NMS tiny
    np.random.seed(0)
    val = build_dataset(hypes, visualize=False, train=False)
    data = val.collate_batch_test([val[0]])
    model = build_model(hypes).eval()
    with torch.no_grad():
        output = {"ego": model(data["ego"])}
    pred, score, gt = val.post_process(data, output)
    assert gt.shape == (len(truth["000012"]["in_range_ids"]), 8, 3)
    assert (pred is None and score is None) or pred.shape[1:] == (8, 3)


# ------------------------------------------------------------------ shipped hypes files


@pytest.mark.parametrize("name", ["dair_point_pillar_intermediate", "dair_point_pillar_intermediate_revqom"])
def test_hypes_files(name: str, root: Path, origins: dict[str, str]) -> None:
    hypes = load_hypes(REPO / "hypes_yaml" / f"{name}.yaml")
    assert hypes["fusion"]["core_method"] == "IntermediateFusionDatasetDAIR"
    assert hypes["preprocess"]["cav_lidar_range"] == [-100.8, -40, -3, 100.8, 40, 1]
    assert hypes["postprocess"]["anchor_args"]["cav_lidar_range"] == [-100.8, -40, -3, 100.8, 40, 1]
    assert tuple(hypes["model"]["args"]["point_pillar_scatter"]["grid_size"]) == (504, 200, 1)
    # OpenCOOD's parser truncates 201.6 / 0.4 = 503.99999999999994; the dataset snaps it back
    assert (hypes["postprocess"]["anchor_args"]["W"], hypes["postprocess"]["anchor_args"]["H"]) == (503, 200)
    assert hypes["train_params"]["max_cav"] == 2
    assert hypes["root_dir"].endswith("train.json") and hypes["validate_dir"].endswith("val.json")
    args = hypes["model"]["args"]
    if name.endswith("revqom"):
        assert args["compression"] == "revqom" and args["revqom"] == REVQOM_BLOCK
    else:
        assert "revqom" not in args
    # the full-size config reads the tiny folder once its placeholders are replaced
    hypes.update(data_dir=str(root), root_dir=str(root / "train.json"), validate_dir=str(root / "val.json"))
    np.random.seed(0)
    item = build_dataset(hypes, visualize=False, train=True)[0]["ego"]
    assert (hypes["postprocess"]["anchor_args"]["W"], hypes["postprocess"]["anchor_args"]["H"]) == (504, 200)
    assert item["cav_num"] == 2 and item["label_dict"]["pos_equal_one"].shape == (100, 252, 2)
    assert item["anchor_box"].shape == (100, 252, 2, 7)


def test_snap_anchor_grid() -> None:
    from revqom_plugin.opencood.datasets.intermediate_fusion_dataset_dair import snap_anchor_grid

    def params(lo: float, hi: float, voxel: float, w: int) -> dict:
        return {"preprocess": {"cav_lidar_range": [lo, -40, -3, hi, 40, 1], "args": {"voxel_size": [voxel, 0.4, 4]}},
                "postprocess": {"anchor_args": {"W": w, "H": 200, "D": 1}}}

    p = params(-100.8, 100.8, 0.4, 503)
    assert snap_anchor_grid(p) == {"W": (503, 504)} and p["postprocess"]["anchor_args"]["W"] == 504
    assert snap_anchor_grid(p) == {}  # idempotent
    p = params(-100.0, 100.1, 0.4, 500)  # 500.25 cells: a real truncation, left alone
    assert snap_anchor_grid(p) == {} and p["postprocess"]["anchor_args"]["W"] == 500
