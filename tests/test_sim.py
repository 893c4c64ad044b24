"""The synthetic OPV2V generator (revqom_plugin.sim), checked with OpenCOOD's own utilities."""

from __future__ import annotations

import copy
import hashlib
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml

pytest.importorskip("open3d")
pytest.importorskip("opencood")

from support.opv2v import tiny_hypes  # noqa: E402

from revqom_plugin.opencood.shims import apply_compat_shims  # noqa: E402
from revqom_plugin.sim.dataset import PROTOCOL, generate_dataset, is_up_to_date  # noqa: E402
from revqom_plugin.sim.geometry import pose_to_matrix  # noqa: E402
from revqom_plugin.sim.presets import SimConfig, SplitConfig, make_preset  # noqa: E402
from revqom_plugin.sim.stats import OPV2V_RANGE, frame_visibility, split_visibility  # noqa: E402
from revqom_plugin.sim.writer import to_yaml  # noqa: E402

MARGIN = 0.03  # metres added to every half extent in the alignment check


@pytest.fixture(scope="module")
def ci_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    apply_compat_shims()
    root = tmp_path_factory.mktemp("synthetic_opv2v")
    proto = generate_dataset(make_preset("ci"), root, workers=1, progress=False)
    assert proto["cached"] is False
    return root


def _train_only(seed: int, frames: int = 2, steps: int = 360, scenarios: int = 1) -> SimConfig:
    cfg = make_preset("ci", seed=seed)
    cfg.splits = [s for s in cfg.splits if s.name == "train"]
    cfg.splits[0].frames = frames
    cfg.splits[0].scenarios = scenarios
    cfg.lidar.azimuth_steps = steps
    return cfg


def _scans(split_dir: Path):
    for yaml_file in sorted(split_dir.glob("*/*/*.yaml")):
        yield yaml_file, yaml_file.with_suffix(".pcd"), yaml_file.with_name(yaml_file.stem + "_object_ids.npy")


def test_pose_matrix_is_opencoods() -> None:
    from opencood.utils.transformation_utils import x_to_world

    rng = np.random.default_rng(0)
    for _ in range(20):
        pose = [*rng.uniform(-100, 100, 3), *rng.uniform(-180, 180, 3)]
        np.testing.assert_allclose(pose_to_matrix(pose), x_to_world(pose), atol=1e-12)


def test_layout_and_protocol(ci_root: Path) -> None:
    cfg = make_preset("ci")
    proto = yaml.safe_load((ci_root / PROTOCOL).read_text())
    assert proto["complete"] and proto["config"] == cfg.to_dict()
    assert {s["seed"] for s in proto["config"]["splits"]} == {1, 2, 3}  # one seed per split
    for split in cfg.splits:
        scenarios = sorted((ci_root / split.name).iterdir())
        assert len(scenarios) == split.scenarios
        for scenario in scenarios:
            agents = sorted(p.name for p in scenario.iterdir())
            assert agents[0] == "1000" and agents[-1] == "9000" and 3 <= len(agents) <= 5
            assert all(len(a) == 4 and a.isdigit() for a in agents)  # string order = numeric order
            for a in agents:
                stamps = sorted(p.stem for p in (scenario / a).glob("*.yaml"))
                assert stamps == [f"{68 + 2 * t:06d}" for t in range(split.frames)]
                for s in stamps:
                    assert (scenario / a / f"{s}.pcd").is_file() and (scenario / a / f"{s}_object_ids.npy").is_file()
            rsu = yaml.safe_load((scenario / "9000" / "000068.yaml").read_text())
            assert rsu["RSU"] is True and rsu["agent_type"] == "rsu" and rsu["ego_speed"] == 0.0
    # towns differ between splits (different seeds, different layouts)
    poses = {s.name: yaml.safe_load((ci_root / s.name / "scenario_000" / "9000" / "000068.yaml").read_text())
             ["lidar_pose"] for s in cfg.splits}
    assert len({tuple(p) for p in poses.values()}) == 3
    # caching: the same request is found up to date and nothing is rewritten
    assert is_up_to_date(cfg, ci_root)
    mtime = (ci_root / PROTOCOL).stat().st_mtime_ns
    assert generate_dataset(cfg, ci_root, progress=False)["cached"] is True
    assert (ci_root / PROTOCOL).stat().st_mtime_ns == mtime
    other = copy.deepcopy(cfg)
    other.lidar.range_noise = 0.03
    assert not is_up_to_date(other, ci_root)


def test_cli_reports_cached(ci_root: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from revqom_plugin.sim.cli import main

    assert main(["--preset", "ci", "--out", str(ci_root), "--no_progress", "--workers", "1"]) == 0
    assert "up to date" in capsys.readouterr().out


def test_yaml_keys_and_round_trip(ci_root: Path) -> None:
    from opencood.hypes_yaml.yaml_utils import load_yaml

    for yaml_file, _, _ in _scans(ci_root / "train"):
        text = yaml_file.read_text()
        params = load_yaml(str(yaml_file))
        assert params == yaml.safe_load(text) and to_yaml(params) == text
        for key in ("lidar_pose", "true_ego_pos", "predicted_ego_pos"):
            assert len(params[key]) == 6 and all(isinstance(v, float) for v in params[key])
        assert isinstance(params["ego_speed"], float) and isinstance(params["RSU"], bool)
        agent = int(yaml_file.parent.name)
        assert agent not in params["vehicles"] and len(params["vehicles"]) > 5
        for vid, v in params["vehicles"].items():
            assert isinstance(vid, int) and 1000 <= vid < 9000
            assert set(v) >= {"location", "center", "angle", "extent", "speed", "type", "num_lidar_hits",
                              "num_lidar_hits_per_agent"}
            assert v["center"] == [0.0, 0.0, v["extent"][2]]
            length, width, height = 2 * np.asarray(v["extent"])
            if v["type"] in ("hatchback", "sedan", "suv"):
                assert 3.9 <= length <= 5.1 and 1.75 <= width <= 2.05 and 1.4 <= height <= 1.75


def _load_scan(pcd_file: Path, ids_file: Path) -> tuple[np.ndarray, np.ndarray]:
    from opencood.utils.pcd_utils import pcd_to_np

    return pcd_to_np(str(pcd_file)), np.load(ids_file).astype(np.int64)


def test_object_points_lie_in_their_boxes(ci_root: Path) -> None:
    """>= 99 % of vehicle points inside their box (+3 cm), boxes projected as OpenCOOD does."""
    from opencood.hypes_yaml.yaml_utils import load_yaml
    from opencood.utils import box_utils
    from opencood.utils.transformation_utils import x1_to_x2

    inside = total = unlabelled = 0
    for yaml_file, pcd_file, ids_file in _scans(ci_root / "train"):
        params = load_yaml(str(yaml_file))
        points, ids = _load_scan(pcd_file, ids_file)
        lidar_pose = params["lidar_pose"]
        unlabelled += int(np.sum((ids >= 0) & ~np.isin(ids, list(params["vehicles"]))))
        for vid, v in params["vehicles"].items():
            mine = points[ids == vid, :3]
            if len(mine) == 0:
                continue
            pose = [*np.add(v["location"], v["center"]), *v["angle"]]
            corners = box_utils.create_bbx(np.add(v["extent"], MARGIN))
            corners = (x1_to_x2(pose, lidar_pose) @ np.c_[corners, np.ones(8)].T).T[:, :3]
            center = box_utils.corner_to_center(corners[None], order="hwl")  # OpenCOOD's 7-dof box
            corners = box_utils.boxes_to_corners_3d(center, order="hwl")[0]
            inside += len(box_utils.get_points_in_rotated_box_3d(mine, corners))
            total += len(mine)
    assert total > 2000
    assert inside >= 0.99 * total, (inside, total)
    assert unlabelled <= 0.005 * total  # hits on vehicles just beyond the 120 m label radius


def test_num_lidar_hits_match_points(ci_root: Path) -> None:
    for split in ("train", "validate", "test"):
        for scenario in sorted((ci_root / split).iterdir()):
            agents = sorted(p.name for p in scenario.iterdir())
            for stamp in sorted(p.stem for p in (scenario / agents[0]).glob("*.yaml")):
                counts = {}
                labels = {}
                for a in agents:
                    folder = scenario / a
                    points, ids = _load_scan(folder / f"{stamp}.pcd", folder / f"{stamp}_object_ids.npy")
                    assert len(points) == len(ids) > 1000
                    assert np.all((points[:, 3] >= 0) & (points[:, 3] <= 1))
                    assert not np.any(ids == int(a))  # no point on the agent itself
                    u, c = np.unique(ids[ids >= 0], return_counts=True)
                    counts[int(a)] = dict(zip(u.tolist(), c.tolist(), strict=True))
                    labels[int(a)] = yaml.safe_load((folder / f"{stamp}.yaml").read_text())
                for a, params in labels.items():
                    pose = params["lidar_pose"]
                    for vid, v in params["vehicles"].items():
                        assert v["num_lidar_hits"] == counts[a].get(vid, 0)
                        assert v["num_lidar_hits_per_agent"] == {b: counts[b].get(vid, 0) for b in counts}
                        assert sum(v["num_lidar_hits_per_agent"].values()) >= 1  # OPV2V label rule
                        assert np.hypot(v["location"][0] - pose[0], v["location"][1] - pose[1]) <= 120.0
                    # only vehicles that some agent hit are labelled
                    hit = {vid for b in counts for vid in counts[b]} - {a}
                    assert set(params["vehicles"]) <= hit


def test_loader_round_trip(ci_root: Path) -> None:
    """IntermediateFusionDataset reads the data; a batch collates (train and test mode)."""
    from opencood.data_utils.datasets import COM_RANGE, build_dataset

    hypes = tiny_hypes("point_pillar_intermediate", ci_root)
    hypes["root_dir"] = str(ci_root / "train")
    hypes["validate_dir"] = str(ci_root / "validate")
    np.random.seed(0)
    dataset = build_dataset(hypes, visualize=False, train=True)
    assert len(dataset) == 3
    scenario = next((ci_root / "train").iterdir())
    agents = sorted(p.name for p in scenario.iterdir())
    assert list(dataset.scenario_database[0])[0] == "1000" and dataset.scenario_database[0]["1000"]["ego"]
    loader = torch.utils.data.DataLoader(dataset, batch_size=2, shuffle=False, num_workers=0,
                                         collate_fn=dataset.collate_batch_train)
    batch = next(iter(loader))["ego"]
    expected = []
    for stamp in ("000068", "000070"):
        poses = [yaml.safe_load((scenario / a / f"{stamp}.yaml").read_text())["lidar_pose"] for a in agents]
        expected.append(sum(np.hypot(p[0] - poses[0][0], p[1] - poses[0][1]) <= COM_RANGE for p in poses))
    assert batch["record_len"].tolist() == expected and expected[0] >= 3
    assert int(batch["object_bbx_mask"].sum()) >= 4
    assert batch["processed_lidar"]["voxel_features"].shape[0] > 1000
    assert int(batch["label_dict"]["pos_equal_one"].sum()) > 0
    # test mode: the large evaluation range and max_num = 100 padding
    test_set = build_dataset(hypes, visualize=False, train=False)
    loader = torch.utils.data.DataLoader(test_set, batch_size=1, shuffle=False, num_workers=0,
                                         collate_fn=test_set.collate_batch_test)
    for item in loader:
        n = int(item["ego"]["object_bbx_mask"].sum())
        assert 5 <= n <= 90 and len(item["ego"]["object_ids"]) == n


def test_deterministic_per_seed(tmp_path: Path) -> None:
    def digest(root: Path) -> dict[str, str]:
        return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
                for p in sorted(root.glob("train/*/*/*")) if p.is_file()}

    a, b, c = tmp_path / "a", tmp_path / "b", tmp_path / "c"
    generate_dataset(_train_only(7, scenarios=2), a, progress=False)
    generate_dataset(_train_only(7, scenarios=2), b, progress=False, workers=2)  # one process each
    generate_dataset(_train_only(8, scenarios=2), c, progress=False)
    da, db, dc = digest(a), digest(b), digest(c)
    assert len(da) >= 36 and da == db
    same = set(da) & set(dc)
    assert not any(da[k] == dc[k] for k in same if k.endswith((".pcd", ".yaml")))
    # --force regenerates (same bytes), an up-to-date folder is left alone
    generate_dataset(_train_only(7, scenarios=2), a, progress=False, force=True)
    assert digest(a) == da


def test_share_of_cars_the_ego_barely_sees(tmp_path: Path) -> None:
    """25-60 % of ground-truth vehicles have < 5 ego points; fusing all agents helps a lot."""
    cfg = make_preset("ci")
    cfg.splits = [SplitConfig("test", scenarios=6, frames=1, seed=2)]
    cfg.lidar.azimuth_steps = 1800  # the default resolution of small / full
    generate_dataset(cfg, tmp_path, progress=False, workers=2)
    stats = split_visibility(tmp_path / "test", OPV2V_RANGE)
    assert stats["gt_vehicles"] >= 100
    assert 0.25 <= stats["share_ego_below"] <= 0.60, stats
    assert stats["share_fused_below"] <= stats["share_ego_below"] - 0.15, stats
    proto = yaml.safe_load((tmp_path / PROTOCOL).read_text())
    v = proto["splits"]["test"]["visibility"]["opv2v_range"]
    assert v["share_ego_below_5"] == pytest.approx(stats["share_ego_below"], abs=1e-3)


def test_visibility_rows_leave_out_the_ego_vehicle() -> None:
    """The collaborator's yaml labels the ego's car; it is not a row (it needs no message),
    while the collaborator's car, labelled by the ego, is."""
    def car(x: float, hits: dict[int, int]) -> dict:
        return {"location": [x, 0.0, 0.0], "center": [0.0, 0.0, 0.8], "angle": [0.0, 0.0, 0.0],
                "extent": [2.0, 1.0, 0.8], "type": "car", "num_lidar_hits_per_agent": hits}

    yamls = {"1000": {"lidar_pose": [0.0, 0.0, 1.8, 0.0, 0.0, 0.0], "vehicles": {1001: car(10.0, {1000: 40})}},
             "1001": {"lidar_pose": [10.0, 0.0, 1.8, 0.0, 0.0, 0.0], "vehicles": {1000: car(0.0, {1001: 30})}}}
    rows = frame_visibility(yamls)
    assert [(r["id"], r["ego"], r["fused"]) for r in rows] == [(1001, 40, 40)]
    assert [r["id"] for r in frame_visibility(yamls, ego="1001")] == [1000]


def test_negative_rsu_id_is_never_the_ego(tmp_path: Path) -> None:
    """V2XSet naming (RSU '-1'): it sorts first; with the rsu_ego_order shim on opencoodx, as on
    OpenCOOD main, the CAV 1000 is the ego and the RSU comes last."""
    from opencood.data_utils.datasets import build_dataset

    cfg = _train_only(3, frames=1)
    cfg.rsu_negative_id = True
    generate_dataset(cfg, tmp_path, progress=False)
    scenario = next((tmp_path / "train").iterdir())
    assert sorted(p.name for p in scenario.iterdir())[0] == "-1"
    hypes = tiny_hypes("point_pillar_intermediate", tmp_path)
    dataset = build_dataset(hypes, visualize=False, train=True)
    db = dataset.scenario_database[0]
    assert list(db)[0] == "1000" and list(db)[-1] == "-1" and db["1000"]["ego"] is True and db["-1"]["ego"] is False
