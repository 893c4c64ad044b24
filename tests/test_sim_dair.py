"""The simulator's DAIR-V2X-C layout (revqom-make-data --layout dair), read by IntermediateFusionDatasetDAIR."""

from __future__ import annotations

import copy
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml

pytest.importorskip("open3d")
pytest.importorskip("opencood")

from revqom_plugin.opencood.shims import apply_compat_shims  # noqa: E402

apply_compat_shims()

from revqom_plugin.opencood.datasets import build_dataset, resolve_dataset  # noqa: E402
from revqom_plugin.opencood.hypes import load_hypes  # noqa: E402
from revqom_plugin.sim.cli import main as sim_main  # noqa: E402
from revqom_plugin.sim.dair import DAIR_RANGE  # noqa: E402
from revqom_plugin.sim.dataset import PROTOCOL, generate_dataset, is_up_to_date  # noqa: E402
from revqom_plugin.sim.presets import make_preset  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
MARGIN = 0.03  # metres added on every side of a box in the alignment check
SPLITS = {"train": "train.json", "validate": "val.json", "test": "test.json"}
EGO, RSU = 1000, 9000


@pytest.fixture(scope="module")
def root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The ``ci`` preset in the DAIR layout, written through the CLI (3 / 2 / 2 frames)."""
    if resolve_dataset("IntermediateFusionDatasetDAIR") != "revqom_plugin":  # pragma: no cover - a DAIR fork
        pytest.skip("the installed OpenCOOD has its own IntermediateFusionDatasetDAIR")
    out = tmp_path_factory.mktemp("synthetic_dair")
    assert sim_main(["--preset", "ci", "--layout", "dair", "--out", str(out), "--no_progress",
                     "--workers", "1"]) == 0
    return out


def _read(path: Path):
    return json.loads(path.read_text())


def _info(root: Path) -> list[dict]:
    return _read(root / "cooperative" / "data_info.json")


def _hypes(root: Path, split_file: Path) -> dict:
    """The shipped DAIR hypes (range [-100.8, -40, -3, 100.8, 40, 1]) on ``root``."""
    hypes = load_hypes(REPO / "hypes_yaml" / "dair_point_pillar_intermediate.yaml")
    hypes.update(data_dir=str(root), root_dir=str(split_file), validate_dir=str(root / "val.json"))
    return hypes


@pytest.fixture(scope="module")
def every_frame(root: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("split") / "all.json"
    path.write_text(json.dumps([Path(e["vehicle_pointcloud_path"]).stem for e in _info(root)]))
    return path


# ------------------------------------------------------------------ files and keys


def test_files_keys_and_protocol(root: Path, capsys: pytest.CaptureFixture[str]) -> None:
    cfg = make_preset("ci")
    cfg.layout = "dair"
    proto = yaml.safe_load((root / PROTOCOL).read_text())
    assert proto["complete"] and proto["config"] == cfg.to_dict()
    assert proto["config"]["layout"] == "dair" and "dair" in proto["config"]
    assert proto["layout"]["name"] == "dair-v2x-c" and set(proto["visibility_ranges"]) == {"dair_range", "square_51m"}
    assert "dair" not in make_preset("ci").to_dict()  # the opv2v config does not carry the dair block
    # caching knows the layout: the same request is up to date, the opv2v one is not
    assert is_up_to_date(cfg, root) and not is_up_to_date(make_preset("ci"), root)
    assert sim_main(["--preset", "ci", "--layout", "dair", "--out", str(root), "--no_progress"]) == 0
    assert "up to date" in capsys.readouterr().out
    assert sim_main(["--preset", "ci", "--layout", "dair", "--no_rsu", "--out", str(root)]) == 2

    info = _info(root)
    assert len(info) == sum(s.scenarios * s.frames for s in cfg.splits) == 7
    veh_ids = [Path(e["vehicle_pointcloud_path"]).stem for e in info]
    inf_ids = [Path(e["infrastructure_pointcloud_path"]).stem for e in info]
    assert len(set(veh_ids)) == len(set(inf_ids)) == 7 and not set(veh_ids) & set(inf_ids)
    assert all(len(i) == 6 and i.isdigit() for i in veh_ids + inf_ids)
    expected, start = {}, 0
    for split in cfg.splits:  # the split files partition the frames, in order
        expected[SPLITS[split.name]] = veh_ids[start:start + split.scenarios * split.frames]
        start += split.scenarios * split.frames
        assert proto["splits"][split.name]["split_file"] == SPLITS[split.name]
    for name, ids in expected.items():
        assert _read(root / name) == ids
    for entry, v, i in zip(info, veh_ids, inf_ids, strict=True):
        assert set(entry) == {"infrastructure_image_path", "infrastructure_pointcloud_path", "vehicle_image_path",
                              "vehicle_pointcloud_path", "cooperative_label_path", "system_error_offset"}
        assert entry["vehicle_image_path"] == f"vehicle-side/image/{v}.jpg"
        assert entry["cooperative_label_path"] == f"cooperative/label_world/{v}.json"
        assert set(entry["system_error_offset"]) == {"delta_x", "delta_y"}
        for path in (entry["vehicle_pointcloud_path"], entry["infrastructure_pointcloud_path"],
                     entry["cooperative_label_path"], f"vehicle-side/calib/novatel_to_world/{v}.json",
                     f"vehicle-side/calib/lidar_to_novatel/{v}.json",
                     f"infrastructure-side/calib/virtuallidar_to_world/{i}.json"):
            assert (root / path).is_file(), path
        calibs = [_read(root / f"vehicle-side/calib/lidar_to_novatel/{v}.json")["transform"],
                  _read(root / f"vehicle-side/calib/novatel_to_world/{v}.json"),
                  _read(root / f"infrastructure-side/calib/virtuallidar_to_world/{i}.json")]
        for calib in calibs:  # DAIR's shapes: 3 x 3 rotation lists, 3 x 1 translations
            assert set(calib) == {"rotation", "translation"}
            assert [len(r) for r in calib["rotation"]] == [3, 3, 3] and [len(t) for t in calib["translation"]] == [1] * 3
            rot = np.array(calib["rotation"])
            np.testing.assert_allclose(rot @ rot.T, np.eye(3), atol=1e-8)
            assert np.linalg.det(rot) == pytest.approx(1.0, abs=1e-8)
        assert abs(calibs[0]["rotation"][1][0] - 1.0) < 1e-9  # the LiDAR -> INS mount turns by 90 degrees
        headers = [(root / entry[k]).read_bytes()[:400].split(b"DATA ")[1].split(b"\n")[0]
                   for k in ("vehicle_pointcloud_path", "infrastructure_pointcloud_path")]
        assert headers == [b"binary", b"ascii"]
        assert b"FIELDS x y z intensity" in (root / entry["vehicle_pointcloud_path"]).read_bytes()[:200]
    # at least one scenario of this seed carries a real system_error_offset
    assert any(abs(e["system_error_offset"]["delta_x"]) + abs(e["system_error_offset"]["delta_y"]) > 0.3
               for e in info)


def test_labels(root: Path) -> None:
    types = set()
    for entry in _info(root):
        labels = _read(root / entry["cooperative_label_path"])
        assert len(labels) > 5
        assert [o["sim_id"] for o in labels] == sorted(o["sim_id"] for o in labels)
        for obj in labels:
            assert set(obj) >= {"type", "world_8_points", "3d_dimensions", "3d_location", "rotation",
                                "system_error_offset", "num_lidar_hits_per_agent"}
            assert obj["system_error_offset"] == entry["system_error_offset"]
            assert obj["sim_id"] != EGO
            types.add(obj["type"])
            c = np.array(obj["world_8_points"])
            dims, loc = obj["3d_dimensions"], obj["3d_location"]
            np.testing.assert_allclose(c.mean(0), [loc["x"], loc["y"], loc["z"]], atol=2e-3)
            # DAIR's corner order: bottom (+l,+w), (+l,-w), (-l,-w), (-l,+w), then the top face
            assert np.linalg.norm(c[0] - c[3]) == pytest.approx(dims["l"], abs=2e-3)
            assert np.linalg.norm(c[0] - c[1]) == pytest.approx(dims["w"], abs=2e-3)
            assert np.linalg.norm(c[4] - c[0]) == pytest.approx(dims["h"], abs=2e-3)
            assert np.all(c[4:, 2] > c[:4, 2])
            forward = c[0, :2] - c[3, :2]
            left = c[0, :2] - c[1, :2]
            assert forward[0] * left[1] - forward[1] * left[0] > 0  # +w is to the left of +l
            yaw = np.arctan2(forward[1], forward[0])
            assert abs(np.angle(np.exp(1j * (yaw - obj["rotation"])))) < 1e-3
            assert obj["type"] in ("Car", "Van", "Truck")
            assert (obj["type"] == "Car") == (obj["sim_type"] in ("hatchback", "sedan", "suv"))
    assert "Car" in types


def test_hit_counts_match_points(root: Path) -> None:
    for entry in _info(root):
        counts = []
        for key in ("vehicle_pointcloud_path", "infrastructure_pointcloud_path"):
            ids = np.load(root / entry[key].replace(".pcd", "_object_ids.npy")).astype(np.int64)
            u, c = np.unique(ids[ids >= 0], return_counts=True)
            counts.append(dict(zip(u.tolist(), c.tolist(), strict=True)))
        assert EGO not in counts[0]  # the ego's own returns are dropped
        labels = _read(root / entry["cooperative_label_path"])
        for obj in labels:
            hits = obj["num_lidar_hits_per_agent"]
            assert hits == {"0": counts[0].get(obj["sim_id"], 0), "1": counts[1].get(obj["sim_id"], 0)}
            assert hits["0"] + hits["1"] >= 1  # labelled: seen by one side at least
        hit = (set(counts[0]) | set(counts[1])) - {EGO}
        assert {o["sim_id"] for o in labels} <= hit


# ------------------------------------------------------------------ through the reader


def _points_in_boxes(root: Path, split_file: Path) -> dict[int, list[int]]:
    """{agent: [points inside their box (+MARGIN), vehicle points of labelled boxes]}, summed over frames,
    boxes and points as IntermediateFusionDatasetDAIR places them in the ego frame."""
    from opencood.utils import box_utils

    dataset = build_dataset(_hypes(root, split_file), visualize=False, train=True)
    order = dataset.params["postprocess"]["order"]
    tally = {0: [0, 0], 1: [0, 0]}
    for idx in range(len(dataset)):
        base = dataset.retrieve_base_data(idx)
        centers, mask, ids = dataset.generate_object_center_dair(base[0]["params"])
        boxes = centers[mask == 1].copy()
        boxes[:, 3:6] += 2 * MARGIN
        corners = box_utils.boxes_to_corners_3d(boxes, order)
        frame = dataset.co_data[dataset.frame_ids[idx]]
        sim_ids = [o["sim_id"] for o in _read(root / frame["cooperative_label_path"])]
        for agent, key in ((0, "vehicle_pointcloud_path"), (1, "infrastructure_pointcloud_path")):
            point_ids = np.load(root / frame[key].replace(".pcd", "_object_ids.npy")).astype(np.int64)
            lidar = base[agent]["lidar_np"]
            assert len(lidar) == len(point_ids)
            to_ego = base[agent]["params"]["transformation_matrix"]
            xyz = lidar[:, :3].astype(np.float64) @ to_ego[:3, :3].T + to_ego[:3, 3]
            for k, obj in enumerate(ids):
                mine = xyz[point_ids == sim_ids[obj]]
                if len(mine):
                    tally[agent][0] += len(box_utils.get_points_in_rotated_box_3d(mine, corners[k]))
                    tally[agent][1] += len(mine)
    return tally


def test_points_lie_in_their_boxes(root: Path, every_frame: Path) -> None:
    """>= 99 % of the points on labelled vehicles lie in their box (+3 cm), from both sides."""
    tally = _points_in_boxes(root, every_frame)
    for agent, (inside, total) in tally.items():
        assert total > (2000 if agent == 0 else 1000), (agent, total)
        assert inside >= 0.99 * total, (agent, inside, total)


@pytest.mark.parametrize("what", ["system_error_offset", "lidar_to_novatel"])
def test_a_wrong_calib_breaks_the_check(root: Path, tmp_path: Path, what: str) -> None:
    """The check above sees a dropped system_error_offset (infrastructure side) and an
    ignored LiDAR -> INS mount (vehicle side)."""
    bad = tmp_path / "bad"
    shutil.copytree(root, bad)
    info = _info(bad)
    shifted = [Path(e["vehicle_pointcloud_path"]).stem for e in info
               if abs(e["system_error_offset"]["delta_x"]) + abs(e["system_error_offset"]["delta_y"]) > 0.3]
    split = tmp_path / "shifted.json"
    split.write_text(json.dumps(shifted))
    if what == "system_error_offset":
        for e in info:
            e["system_error_offset"] = ""
        (bad / "cooperative" / "data_info.json").write_text(json.dumps(info))
        broken, intact = 1, 0
    else:
        for path in (bad / "vehicle-side/calib/lidar_to_novatel").glob("*.json"):
            calib = _read(path)
            calib["transform"]["rotation"] = np.eye(3).tolist()
            path.write_text(json.dumps(calib))
        broken, intact = 0, None
    tally = _points_in_boxes(bad, split)
    inside, total = tally[broken]
    assert total > 0 and inside < 0.9 * total, tally
    if intact is not None:
        assert tally[intact][0] >= 0.99 * tally[intact][1] > 0


def test_reader_items(root: Path) -> None:
    """Frames with both agents and ground truth; a training batch collates (shipped DAIR hypes)."""
    np.random.seed(0)
    train = build_dataset(_hypes(root, root / "train.json"), visualize=False, train=True)
    assert train.frame_ids == _read(root / "train.json") and len(train) == 3
    loader = torch.utils.data.DataLoader(train, batch_size=2, shuffle=False, num_workers=0,
                                         collate_fn=train.collate_batch_train)
    batch = next(iter(loader))["ego"]
    assert batch["record_len"].tolist() == [2, 2]
    assert batch["prior_encoding"][..., 2].tolist() == [[0.0, 1.0], [0.0, 1.0]]  # agent 1 = infrastructure
    assert sorted(batch["processed_lidar"]["voxel_coords"][:, 0].unique().tolist()) == [0, 1, 2, 3]
    for i in range(2):
        n = int(batch["object_bbx_mask"][i].sum())
        assert 5 <= n <= 90
    assert int(batch["label_dict"]["pos_equal_one"].sum()) > 0
    val = build_dataset(_hypes(root, root / "train.json"), visualize=False, train=False)
    assert val.frame_ids == _read(root / "val.json")
    item = val[0]["ego"]
    assert item["cav_num"] == 2 and int(item["object_bbx_mask"].sum()) >= 5
    # the protocol's ground truth per frame (DAIR range, z widened as the reader) is the reader's
    proto = yaml.safe_load((root / PROTOCOL).read_text())
    assert proto["visibility_ranges"]["dair_range"] == list(DAIR_RANGE)
    gt = [int(train[i]["ego"]["object_bbx_mask"].sum()) for i in range(len(train))]
    v = proto["splits"]["train"]["visibility"]["dair_range"]
    assert v["gt_vehicles"] == sum(gt) and v["gt_per_frame_max"] == max(gt)


# ------------------------------------------------------------------ determinism


def _tiny(seed: int):
    cfg = make_preset("ci", seed=seed)
    cfg.layout = "dair"
    cfg.splits = [s for s in cfg.splits if s.name == "train"]
    cfg.splits[0].frames = 1
    cfg.lidar.azimuth_steps = 360
    return cfg


def test_deterministic_per_seed(tmp_path: Path) -> None:
    def files(root: Path) -> dict[str, bytes]:
        return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*"))
                if p.is_file() and p.name != PROTOCOL}

    a, b, c = tmp_path / "a", tmp_path / "b", tmp_path / "c"
    for out, seed in ((a, 7), (b, 7), (c, 8)):
        generate_dataset(_tiny(seed), out, progress=False)
    fa, fb, fc = files(a), files(b), files(c)
    checked = ["vehicle-side/velodyne/000000.pcd", "infrastructure-side/velodyne/500000.pcd",
               "cooperative/label_world/000000.json"]
    assert set(checked) <= set(fa) and fa == fb  # same seed: identical bytes, every file
    assert all(fa[k] != fc[k] for k in checked)
    # another layout in the same folder replaces this one
    opv2v = copy.deepcopy(_tiny(7))
    opv2v.layout = "opv2v"
    generate_dataset(opv2v, a, progress=False)
    assert (a / "train").is_dir() and not (a / "cooperative").exists() and not (a / "train.json").exists()


def test_visibility_split_reads_the_cooperative_labels(root: Path, tmp_path: Path) -> None:
    """Ego-visible / collaboration-only labels of every test box from the label file's hit counts."""
    from revqom_plugin.opencood.metrics import COLLAB_ONLY, EGO_VISIBLE, MIN_EGO_HITS, UNSEEN
    from revqom_plugin.opencood.frames import frame_detection_regions, frame_visibility_labels, gt_boxes_with_ids

    val = build_dataset(_hypes(root, root / "train.json"), visualize=False, train=False)
    seen = []
    for idx in range(len(val)):
        batch = val.collate_batch_test([val[idx]])
        gt = val.post_processor.generate_gt_bbx(batch)
        labels = frame_visibility_labels(val, idx, batch, gt)
        _, ids = gt_boxes_with_ids(batch, val.post_processor.params["order"])
        frame = next(e for e in _info(root) if Path(e["vehicle_pointcloud_path"]).stem == val.frame_ids[idx])
        objects = _read(root / frame["cooperative_label_path"])
        assert labels is not None and len(labels) == len(ids) == len(gt)
        for object_id, label in zip(ids, labels):
            hits = objects[object_id]["num_lidar_hits_per_agent"]
            expected = EGO_VISIBLE if hits["0"] >= MIN_EGO_HITS else COLLAB_ONLY if hits["1"] >= 1 else UNSEEN
            assert label == expected, (object_id, hits)
        # the GT boxes taken as detections: the vehicle's points on a car it sees lie in its footprint
        regions = frame_detection_regions(val, idx, gt)
        assert [r for r, label in zip(regions, labels) if label == EGO_VISIBLE] == \
            [EGO_VISIBLE] * labels.count(EGO_VISIBLE)
        seen += labels
    assert EGO_VISIBLE in seen

    plain = tmp_path / "no_counts"  # labels as real DAIR-V2X writes them: no hit counts, no split
    shutil.copytree(root, plain)
    for objects_path in {plain / e["cooperative_label_path"] for e in _info(plain)}:
        objects = _read(objects_path)
        for obj in objects:
            obj.pop("num_lidar_hits_per_agent")
        objects_path.write_text(json.dumps(objects))
    val = build_dataset(_hypes(plain, plain / "train.json"), visualize=False, train=False)
    batch = val.collate_batch_test([val[0]])
    assert frame_visibility_labels(val, 0, batch, val.post_processor.generate_gt_bbx(batch)) is None
