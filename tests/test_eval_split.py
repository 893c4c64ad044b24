"""AP split into ego-visible and collaboration-only objects ("don't care" matching)."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
import torch

pytest.importorskip("opencood")

from revqom_plugin.opencood.shims import apply_compat_shims
from revqom_plugin.opencood.metrics import (
    COLLAB_ONLY,
    EGO_VISIBLE,
    UNSEEN,
    DetectionStats,
    VISIBILITY_SUBSETS_VERSION,
    SplitDetectionStats,
    match_with_dont_care,
    visibility_label,
)

E, C = EGO_VISIBLE, COLLAB_ONLY


def corners(centres: list[tuple[float, float]]) -> torch.Tensor:
    """Axis-aligned 4 x 2 m cars at the given BEV centres, as OpenCOOD's [N, 8, 3] corners."""
    apply_compat_shims()
    from opencood.utils.box_utils import boxes_to_corners_3d

    boxes = torch.tensor([[x, y, 0.0, 1.5, 2.0, 4.0, 0.0] for x, y in centres])  # x y z h w l yaw
    return boxes_to_corners_3d(boxes, order="hwl")


def test_visibility_label() -> None:
    assert visibility_label({1000: 3, 1001: 0}, 1000) == E
    assert visibility_label({1000: 0, 9000: 5}, 1000) == C
    assert visibility_label({1000: 0, 9000: 0}, 1000) == UNSEEN
    assert visibility_label(None, 1000) == UNSEEN
    assert visibility_label({1000: 2, 9000: 5}, 1000, min_ego_hits=3) == C


def test_perfect_detections_give_ap_one_on_both_subsets() -> None:
    stats = SplitDetectionStats()
    gt = corners([(0, 0), (10, 0), (20, 0), (30, 5)])
    stats.add_frame(gt.clone(), torch.tensor([0.9, 0.8, 0.7, 0.6]), gt, [E, C, E, C])
    stats.add_frame(corners([(5, 5)]), torch.tensor([0.5]), corners([(5, 5)]), [C])
    summary = stats.summary()
    for key in ("ap30", "ap50", "ap70"):
        assert summary[f"{key}_ego_visible"] == pytest.approx(1.0)
        assert summary[f"{key}_collab_only"] == pytest.approx(1.0)
    assert summary["num_gt_ego_visible"] == 2 and summary["num_gt_collab_only"] == 3


def test_detection_on_dont_care_box_does_not_lower_precision() -> None:
    gt = corners([(0, 0), (10, 0)])
    # The highest score is on the collab-only box: for the ego subset it must be ignored.
    tp, fp, scores = match_with_dont_care(gt.flip(0), torch.tensor([0.9, 0.5]), gt, [True, False], 0.5)
    assert tp == [1] and fp == [0] and scores == [0.5]
    stats = SplitDetectionStats()
    # + a false positive far away, below the TP score: precision stays 1 until full recall
    preds = torch.cat([gt.flip(0), corners([(60, 60)])])
    stats.add_frame(preds, torch.tensor([0.9, 0.5, 0.1]), gt, [E, C])
    assert stats.average_precision(E, 0.5) == pytest.approx(1.0)
    assert stats.average_precision(C, 0.5) == pytest.approx(1.0)
    # Without the split the same frame is evaluated on both boxes, also AP 1
    whole = DetectionStats()
    whole.add_frame(preds, torch.tensor([0.9, 0.5, 0.1]), gt)
    assert whole.average_precision(0.5) == pytest.approx(1.0)
    # Unseen boxes are "don't care" in both subsets
    unseen = SplitDetectionStats()
    unseen.add_frame(corners([(30, 0), (0, 0)]), torch.tensor([0.99, 0.2]), corners([(0, 0), (30, 0)]), [E, UNSEEN])
    assert unseen.average_precision(E, 0.5) == pytest.approx(1.0)
    assert unseen.num_gt[E] == 1 and unseen.num_gt[C] == 0
    assert math.isnan(unseen.average_precision(C, 0.5))


def test_missing_collab_only_boxes_gives_collab_ap_zero_ego_unaffected() -> None:
    stats = SplitDetectionStats()
    gt = corners([(0, 0), (10, 0), (20, 0), (40, 0)])
    labels = [E, C, E, C]
    stats.add_frame(corners([(0, 0), (20, 0)]), torch.tensor([0.9, 0.3]), gt, labels)
    summary = stats.summary()
    assert summary["ap50_ego_visible"] == pytest.approx(1.0)
    assert summary["ap50_collab_only"] == 0.0
    # a false positive (hits nothing) in the middle of the ranking lowers the ego AP as usual
    fp = SplitDetectionStats()
    fp.add_frame(corners([(0, 0), (70, 70), (20, 0)]), torch.tensor([0.9, 0.5, 0.3]), gt, labels)
    assert fp.average_precision(E, 0.5) == pytest.approx(0.5 * 1.0 + 0.5 * 2 / 3)


def test_no_predictions_and_label_count_checked() -> None:
    stats = SplitDetectionStats()
    stats.add_frame(None, None, corners([(0, 0)]), [E])
    assert stats.average_precision(E, 0.5) == 0.0
    with pytest.raises(ValueError, match="labels"):
        stats.add_frame(None, None, corners([(0, 0)]), [E, C])


# --------------------------------------------------------------------------------------
# On real batches of the synthetic data (sim preset "ci") and through inference.evaluate
# --------------------------------------------------------------------------------------

FAST = ["--epochs", "1", "--max_batches", "1", "--num_workers", "0", "--device", "cpu", "--no_validation"]


@pytest.fixture(scope="module")
def sim_root(tmp_path_factory: pytest.TempPathFactory):
    pytest.importorskip("open3d")
    from revqom_plugin.sim.cli import main as sim_main

    apply_compat_shims()
    root = tmp_path_factory.mktemp("sim_ci")
    assert sim_main(["--preset", "ci", "--out", str(root), "--no_progress"]) == 0
    return root


def test_gt_boxes_map_to_vehicle_ids_and_ego_hits(sim_root) -> None:
    import yaml
    from opencood.data_utils.datasets import build_dataset
    from support.opv2v import tiny_hypes

    from revqom_plugin.opencood.frames import (
        frame_detection_regions,
        frame_visibility_labels,
        frame_yamls,
        gt_boxes_with_ids,
    )

    hypes = tiny_hypes("point_pillar_intermediate", sim_root)
    hypes["validate_dir"] = str(sim_root / "test")
    dataset = build_dataset(hypes, visualize=False, train=False)
    assert len(dataset) == 2
    for idx in range(len(dataset)):
        batch = dataset.collate_batch_test([dataset[idx]])
        gt = dataset.post_processor.generate_gt_bbx(batch)
        corners, ids = gt_boxes_with_ids(batch, dataset.post_processor.params["order"])
        assert torch.equal(corners, gt) and len(set(ids)) == len(ids) == len(gt)
        labels = frame_visibility_labels(dataset, idx, batch, gt)
        ego, paths = frame_yamls(dataset, idx)
        assert ego == "1000" and set(paths) == {"1000", "1001", "1002", "9000"}
        ego_vehicles = yaml.safe_load(Path(paths[ego]).read_text())["vehicles"]
        assert int(ego) in {int(i) for i in ids}  # the collaborators label the ego's own car ...
        for vid, label in zip(ids, labels):
            if int(vid) == int(ego):  # ... which no subset counts: found at the origin without a message
                assert label == UNSEEN
            if vid in ego_vehicles:
                entry = ego_vehicles[vid]
                assert entry["num_lidar_hits"] == entry["num_lidar_hits_per_agent"][1000]
                assert (label == EGO_VISIBLE) == (entry["num_lidar_hits"] >= 1), vid
                if label == COLLAB_ONLY:
                    assert sum(entry["num_lidar_hits_per_agent"].values()) >= 1
        assert set(labels) <= {EGO_VISIBLE, COLLAB_ONLY, UNSEEN} and EGO_VISIBLE in labels
        # the GT boxes taken as detections: the ego's points on a car it sees lie in its
        # footprint; its own car has none of its points (a blind area)
        regions = frame_detection_regions(dataset, idx, gt)
        for vid, label, region in zip(ids, labels, regions):
            if label == EGO_VISIBLE:
                assert region == EGO_VISIBLE, vid
            if int(vid) == int(ego):
                assert region == COLLAB_ONLY


def test_no_hit_counts_means_no_split(tmp_path) -> None:
    from opencood.data_utils.datasets import build_dataset
    from support.opv2v import tiny_hypes, write_tiny_opv2v

    from revqom_plugin.opencood.frames import frame_visibility_labels

    apply_compat_shims()
    write_tiny_opv2v(tmp_path, "validate", scenarios=1, frames=1, cavs=2, seed=4)
    hypes = tiny_hypes("point_pillar_intermediate", tmp_path)
    dataset = build_dataset(hypes, visualize=False, train=False)
    batch = dataset.collate_batch_test([dataset[0]])
    gt = dataset.post_processor.generate_gt_bbx(batch)
    assert frame_visibility_labels(dataset, 0, batch, gt) is None


def test_evaluate_writes_split_keys(sim_root, tmp_path) -> None:
    import json

    from support.opv2v import tiny_hypes

    from revqom_plugin.opencood import inference, train
    from revqom_plugin.opencood.hypes import save_hypes

    hypes = tiny_hypes("point_pillar_fcooper", sim_root)
    hypes["train_params"]["batch_size"] = 1
    save_hypes(hypes, tmp_path / "raw.yaml")
    model_dir = tmp_path / "model"
    assert train.main(["--hypes_yaml", str(tmp_path / "raw.yaml"), "--out", str(model_dir), *FAST]) == 0
    summary = inference.evaluate(str(model_dir), dataset_dir=str(sim_root / "test"), num_workers=0,
                                 device_name="cpu")
    assert json.loads((model_dir / "eval_summary.json").read_text())["num_gt_ego_visible"] == \
        summary["num_gt_ego_visible"]
    for key in ("ap30", "ap50", "ap70"):
        for subset in ("ego_visible", "collab_only"):
            value = summary[f"{key}_{subset}"]
            assert math.isnan(value) or 0.0 <= value <= 1.0
    # the ci preset's two test frames: every collaboration-only box is the ego's own car, in no subset now
    assert summary["num_gt_ego_visible"] > 0 and "num_gt_collab_only" in summary
    assert summary["num_gt_ego_visible"] + summary["num_gt_collab_only"] <= 2 * 34
    assert summary["visibility_subsets_version"] == VISIBILITY_SUBSETS_VERSION


def test_false_positive_counts_only_in_the_subset_of_its_area() -> None:
    from revqom_plugin.opencood.metrics import region_label

    assert region_label(0) == C and region_label(1) == E and region_label(2, min_ego_hits=3) == C
    gt = corners([(0, 0), (10, 0)])
    labels = [E, C]
    # the highest score is a false positive where the ego sees the ground: it costs the
    # ego-visible subset its precision, the collaboration-only subset nothing
    preds = torch.cat([corners([(-20, 0)]), gt])
    scores = torch.tensor([0.9, 0.8, 0.7])
    stats = SplitDetectionStats()
    stats.add_frame(preds, scores, gt, labels, regions=[E, E, C])
    assert stats.average_precision(E, 0.5) == pytest.approx(0.5)
    assert stats.average_precision(C, 0.5) == pytest.approx(1.0)
    # in the ego's blind area it is the collaboration-only subset's false positive
    blind = SplitDetectionStats()
    blind.add_frame(preds, scores, gt, labels, regions=[C, E, C])
    assert blind.average_precision(E, 0.5) == pytest.approx(1.0)
    assert blind.average_precision(C, 0.5) == pytest.approx(0.5)
    # without regions every unmatched detection is a false positive of both subsets (version 2)
    both = SplitDetectionStats()
    both.add_frame(preds, scores, gt, labels)
    assert both.average_precision(E, 0.5) == pytest.approx(0.5)
    assert both.average_precision(C, 0.5) == pytest.approx(0.5)
    summary = stats.summary(resamples=0)
    assert summary["recall50_ego_visible"] == 1.0 and summary["recall50_collab_only"] == 1.0
    with pytest.raises(ValueError, match="region labels for 3 detections"):
        stats.add_frame(preds, scores, gt, labels, regions=[E])


def test_points_in_footprints_of_rotated_boxes() -> None:
    import numpy as np
    from opencood.utils.box_utils import boxes_to_corners_3d

    from revqom_plugin.opencood.frames import points_in_footprints

    apply_compat_shims()
    # a 4 x 2 m car at (10, 5) turned 90 degrees: its footprint spans x 9..11, y 3..7
    box = boxes_to_corners_3d(torch.tensor([[10.0, 5.0, 0.0, 1.5, 2.0, 4.0, math.pi / 2]]), order="hwl").numpy()
    points = np.array([[10.0, 5.0], [10.9, 6.9], [9.2, 3.1], [11.5, 5.0], [10.0, 7.5], [12.0, 9.0]])
    assert points_in_footprints(points, box).tolist() == [3]
    assert points_in_footprints(points, np.zeros((0, 8, 3))).tolist() == []
