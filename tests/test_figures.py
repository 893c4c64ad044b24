"""Demo figures: stage-1 code maps with usage percentages and the BEV detection picture."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import numpy as np
import pytest
import torch

pytest.importorskip("opencood")
pytest.importorskip("matplotlib")

from revqom_plugin.experiments.figures import write_demo_figures  # noqa: E402
from revqom_plugin.opencood.shims import apply_compat_shims  # noqa: E402
from revqom_plugin.plots import (  # noqa: E402
    DISTINCT_COLOURS,
    CodePalette,
    bev_detection_figure,
    code_maps_figure,
    code_share_percent,
    codebook_assignment_figure,
    draw_bev_detections,
    draw_code_maps,
    draw_codebook_assignment,
    draw_rate_accuracy,
    legend_labels,
    rate_accuracy_plot,
)

PNG = b"\x89PNG\r\n\x1a\n"


def texts(fig) -> set[str]:
    """Every text a figure shows: titles, axis labels, tick labels, legends, free text."""
    found = {t.get_text() for t in fig.findobj(lambda artist: hasattr(artist, "get_text"))}
    return {t for t in found if t}


def test_code_share_percent_matches_a_hand_count() -> None:
    codes = np.array([[0, 0, 1], [3, 0, 1]])  # 3 x code 0, 2 x code 1, 1 x code 3 of 6 pixels
    np.testing.assert_allclose(code_share_percent(codes, 4), [50.0, 100 / 3, 0.0, 100 / 6])
    np.testing.assert_allclose(code_share_percent(torch.tensor(codes), 5).sum(), 100.0)
    with pytest.raises(ValueError, match="outside"):
        code_share_percent(codes, 3)


def test_palette_gives_the_most_used_codes_distinct_colours() -> None:
    from matplotlib.colors import to_hex

    assert len({to_hex(c) for c in DISTINCT_COLOURS}) == len(DISTINCT_COLOURS)
    rng = np.random.default_rng(0)
    codes = rng.integers(0, 64, (32, 32))
    codes[:16] = 7  # code 7 covers half the map: light blue, as the paper's background
    palette = CodePalette([codes], 64)
    assert palette.shown[0] == 7 and palette.colour(7) == "#a6cee3"
    assert len(palette.shown) == len(DISTINCT_COLOURS) and palette.has_others
    shown_colours = [palette.colour(k) for k in palette.shown]
    assert len(set(shown_colours)) == len(shown_colours)  # no two shown codes alike
    others = [k for k in range(64) if k not in palette.shown]
    assert {palette.colour(k) for k in others} == {"#9e9e9e"}
    assert palette.tick_labels()[0] == "code 7" and palette.tick_labels()[-1] == "other codes"
    small = CodePalette([np.array([[1, 2], [2, 2]])], 4)
    assert small.shown == [2, 1] and not small.has_others and small.colormap().N == 2


def test_codebook_assignment_figure_labels_and_png(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    vehicle, rsu = rng.integers(0, 16, (32, 48)), np.zeros((32, 48), dtype=int)
    fig = draw_codebook_assignment(vehicle, rsu, 16, ("ego (1000)", "RSU 9000"), extent=(-32, 32, -32, 32))
    shown = texts(fig)
    assert "Codebook assignment, stage 1 (K=16)" in shown
    assert any(t.startswith("ego (1000): stage-1 codes") for t in shown)
    assert "RSU 9000: stage-1 codes (1 of 16 used)" in shown
    assert {"x (m, ego frame)", "y (m)", "code (colours by usage)"} <= shown
    assert any(t.startswith("code 0: ") and t.endswith("%") for t in shown)
    path = codebook_assignment_figure(vehicle, rsu, 16, tmp_path / "codes.png")
    assert path.read_bytes()[:8] == PNG and path.stat().st_size > 5000
    with pytest.raises(ValueError, match=r"\[H, W\]"):
        codebook_assignment_figure(np.zeros((2, 4, 4), int), np.zeros((4, 4), int), 4, tmp_path / "bad.png")


def test_code_maps_figure_has_a_panel_per_agent_and_stage(tmp_path: Path) -> None:
    codes = np.random.default_rng(1).integers(0, 8, (3, 2, 16, 16))
    fig = draw_code_maps(codes, ["ego (1000)", "CAV 1001", "RSU 9000"], 8, extent=(-32, 32, -32, 32))
    shown = texts(fig)
    for agent in ("ego (1000)", "CAV 1001", "RSU 9000"):
        for stage in (1, 2):
            assert f"{agent}, stage {stage}" in shown
    assert "RVQ code maps (K=8, 2 stages)" in shown and "code (colours by usage)" in shown
    with pytest.raises(ValueError, match="agents"):
        draw_code_maps(codes, ["ego"], 8)
    path = code_maps_figure(codes, ["a", "b", "c"], 8, tmp_path / "maps.png")
    assert path.read_bytes()[:8] == PNG and path.stat().st_size > 5000


def test_bev_detection_figure_labels_and_png(tmp_path: Path) -> None:
    apply_compat_shims()
    from opencood.utils.box_utils import boxes_to_corners_3d

    rng = np.random.default_rng(0)
    boxes = torch.tensor([[5.0, 0.0, 0.0, 1.5, 2.0, 4.0, 0.3], [-8.0, 6.0, 0.0, 1.5, 2.0, 4.0, 0.0],
                          [60.0, 0.0, 0.0, 1.5, 2.0, 4.0, 0.0]])  # the last one outside the view
    gt = boxes_to_corners_3d(boxes, order="hwl").numpy()
    agents = [("ego (1000)", rng.uniform(-20, 20, (2000, 4))), ("RSU 9000", rng.uniform(-30, 30, (500, 4)))]
    fig = draw_bev_detections(agents, gt, gt[:1] + 0.3, "frame 3", lidar_range=(-25.6, -25.6, 25.6, 25.6))
    shown = texts(fig)
    assert {"frame 3", "x (m, ego LiDAR frame)", "y (m)", "ego", "ego (1000): 2000 points"} <= shown
    assert "ground truth (2 in view)" in shown and "prediction (1 in view)" in shown
    assert any(t.startswith("RSU 9000: ") for t in shown)
    path = bev_detection_figure(agents, gt, None, tmp_path / "bev.png", lidar_range=(-25.6, -25.6, 25.6, 25.6))
    assert path.read_bytes()[:8] == PNG and path.stat().st_size > 5000
    assert "prediction (0 in view)" in texts(draw_bev_detections(agents, gt, None))


def test_rate_accuracy_plot_names_methods_and_labels_the_level_inside(tmp_path: Path) -> None:
    summaries = [
        {"method": "CoBEVT", "codec": "raw", "bytes_per_agent_frame": 2.0e6, "ap50": 0.6, "ap70": 0.4},
        {"method": "CoBEVT + ReVQom", "codec": "revqom", "K": 64, "n_q": 3, "bytes_per_agent_frame": 9254,
         "ap50": 0.58, "ap70": 0.37},
        {"method": "CoBEVT + ReVQom", "codec": "revqom", "K": 4, "n_q": 3, "bytes_per_agent_frame": 3110,
         "ap50": 0.5, "ap70": 0.3},
        {"method": "Where2comm", "codec": "where2comm", "comm_thre": 0.1, "bytes_per_agent_frame": 4.0e4,
         "ap50": 0.55, "ap70": 0.33},
        {"method": "No collaboration", "codec": "raw", "bytes_per_agent_frame": 0.0, "ap50": 0.4, "ap70": 0.2},
        {"method": "Where2comm", "codec": "where2comm", "comm_thre": 0.6, "bytes_per_agent_frame": 0.0,
         "ap50": 0.1, "ap70": 0.02},
    ]
    fig = draw_rate_accuracy(summaries)
    shown = texts(fig)
    assert {"ReVQom K=64, n_q=3", "ReVQom K=4, n_q=3", "Where2comm threshold 0.1", "raw features"} <= shown
    assert {"AP@0.5", "AP@0.7", "AP@0.5 (test split)"} <= shown
    assert not any(t.startswith("AP@3") or t.startswith("AP@5") for t in shown)
    assert {"No collaboration (0 bytes)", "Where2comm threshold 0.6 (0 bytes)"} <= shown  # levels in the legend
    named = {**summaries[-1], "family": "trained as CoBEVT"}  # a level of a named curve says which
    assert "Where2comm threshold 0.6 [trained as CoBEVT] (0 bytes)" in texts(draw_rate_accuracy([named]))
    level = next(t for t in fig.axes[0].texts if t.get_text() == "0.400")
    x, y = level.get_position()
    assert 0.0 <= x <= 1.0 and fig.axes[0].get_ylim()[0] <= y <= fig.axes[0].get_ylim()[1]  # inside the axes
    assert level.get_horizontalalignment() == "right"  # nothing sends just above 0.4
    path = rate_accuracy_plot(summaries, tmp_path / "rate.png")
    assert path.read_bytes()[:8] == PNG and path.stat().st_size > 5000
    near_the_level_on_the_right = {**summaries[0], "ap50": 0.42}  # raw features at 2e6 bytes, just above 0.4
    fig = draw_rate_accuracy([near_the_level_on_the_right, *summaries[1:]])
    level = next(t for t in fig.axes[0].texts if t.get_text() == "0.400")
    assert level.get_horizontalalignment() == "left" and level.get_position()[0] == 0.01  # written where it is free


def test_rate_accuracy_legend_tells_points_of_one_setting_apart() -> None:
    same = {"codec": "revqom", "K": 64, "n_q": 3, "bytes_per_agent_frame": 9254, "ap50": 0.5, "ap70": 0.3}
    summaries = [{**same, "method": "the zoo's"}, {**same, "method": "fine-tuned here"},
                 {**same, "K": 4, "method": "K4", "bytes_per_agent_frame": 3110}]
    assert legend_labels(summaries) == ["ReVQom K=64, n_q=3 [the zoo's]", "ReVQom K=64, n_q=3 [fine-tuned here]",
                                        "ReVQom K=4, n_q=3"]
    assert set(legend_labels(summaries)) <= texts(draw_rate_accuracy(summaries))


def test_rate_accuracy_families_are_drawn_apart_with_their_seed_spread() -> None:
    """Points with their own ``family`` are not joined to the codec's other points; a mean
    over seeds (``ap50_std``) gets an error bar of that length."""
    base = {"codec": "revqom", "K": 64, "n_q": 3, "bytes_per_agent_frame": 9254, "ap70": 0.3}
    summaries = [{**base, "method": "seeds", "family": "ReVQom-S", "ap50": 0.5, "ap50_std": 0.04},
                 {**base, "method": "own ego", "family": "own ego", "ap50": 0.6},
                 {**base, "method": "K4", "K": 4, "bytes_per_agent_frame": 3110, "ap50": 0.3}]
    axis = draw_rate_accuracy(summaries, keys=("ap50",)).axes[0]
    assert not [line for line in axis.get_lines() if len(line.get_xdata()) > 1]  # one point a family: no joins
    bars = [c for c in axis.collections if c.__class__.__name__ == "LineCollection"]
    assert len(bars) == 1
    (_, low), (_, high) = bars[0].get_segments()[0]
    assert (low, high) == pytest.approx((0.46, 0.54))


@pytest.fixture(scope="module")
def trained(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    pytest.importorskip("open3d")
    from support.opv2v import tiny_hypes

    from revqom_plugin.opencood import train
    from revqom_plugin.opencood.hypes import save_hypes
    from revqom_plugin.sim.cli import main as sim_main

    apply_compat_shims()
    base = tmp_path_factory.mktemp("figures")
    root = base / "sim"
    assert sim_main(["--preset", "ci", "--out", str(root), "--no_progress"]) == 0
    hypes = tiny_hypes("point_pillar_fcooper", root)
    hypes["train_params"]["batch_size"] = 1
    hypes = copy.deepcopy(hypes)
    hypes["model"]["args"]["compression"] = "revqom"
    hypes["model"]["args"]["revqom"] = {"codebook_size": 16, "num_stages": 3}
    save_hypes(hypes, base / "revqom.yaml")
    model_dir = base / "revqom_model"
    assert train.main(["--hypes_yaml", str(base / "revqom.yaml"), "--out", str(model_dir), "--epochs", "1",
                       "--max_batches", "1", "--num_workers", "0", "--device", "cpu", "--no_validation"]) == 0
    return model_dir, root


def test_write_demo_figures(trained: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    model_dir, root = trained
    out = tmp_path / "figs"
    written = write_demo_figures({"revqom": model_dir, "raw": tmp_path / "missing"}, out, root / "test",
                                 device_name="cpu")
    printed = capsys.readouterr().out
    assert "skipping 'raw'" in printed
    assert [p.name for p in written] == ["codebook_assignment.png", "bev_detection.png"]
    for path in written:
        assert path.parent == out and path.read_bytes()[:8] == PNG and path.stat().st_size > 10000
    assert write_demo_figures({"revqom": tmp_path / "missing"}, out, root / "test") == []


def test_rsu_row_and_stage_one_indices(trained: tuple[Path, Path]) -> None:
    from revqom_plugin.opencood.builder import build_model
    from revqom_plugin.opencood.checkpoint import load_strict
    from revqom_plugin.opencood.datasets import build_dataset
    from revqom_plugin.opencood.frames import frame_with_rsu
    from revqom_plugin.opencood.hypes import load_hypes
    from revqom_plugin.opencood.slots import codec_slots

    model_dir, root = trained
    hypes = load_hypes(model_dir / "config.yaml")
    hypes["validate_dir"] = str(root / "test")
    model = build_model(hypes)
    load_strict(model, str(model_dir))
    model.eval()
    dataset = build_dataset(hypes, visualize=False, train=False)
    idx, agents = frame_with_rsu(dataset)
    assert [a["folder"] for a in agents] == ["1000", "1001", "1002", "9000"]
    assert [a["rsu"] for a in agents] == [False, False, False, True] and agents[-1]["row"] == 3
    batch = dataset.collate_batch_test([dataset[idx]])
    assert int(batch["ego"]["record_len"][0]) == len(agents)
    with torch.no_grad():
        model(batch["ego"])
    indices = codec_slots(model)[0].last.indices
    assert indices.shape[:2] == (4, 3) and int(indices.max()) < 16


def test_infer_save_vis_and_npy(trained: tuple[Path, Path], tmp_path: Path) -> None:
    from revqom_plugin.experiments import compare
    from revqom_plugin.opencood import inference

    model_dir, root = trained
    vis = tmp_path / "vis"
    assert inference.main(["--model_dir", str(model_dir), "--dataset_dir", str(root / "test"), "--num_workers", "0",
                           "--device", "cpu", "--save_vis", str(vis), "--vis_frames", "1", "--save_npy",
                           "--tag", "vis"]) == 0
    assert sorted(p.name for p in vis.iterdir()) == ["bev_0000.png", "codes_0000.png"]
    for path in vis.iterdir():
        assert path.read_bytes()[:8] == PNG and path.stat().st_size > 10000
    summary = json.loads((model_dir / "eval_summary_vis.json").read_text())
    npy = model_dir / "npy_vis"
    frames = summary["num_frames"]
    assert len(list(npy.glob("*_gt.npy"))) == frames == len(list(npy.glob("*_codes.npy")))
    codes = np.load(npy / "0000_codes.npy")
    assert codes.ndim == 4 and codes.shape[1] == 3 and 0 <= codes.min() and codes.max() < 16
    pred, score = np.load(npy / "0000_pred.npy"), np.load(npy / "0000_score.npy")
    assert pred.shape[1:] == (8, 3) and len(score) == len(pred)
    assert np.load(npy / "0000_pcd.npy").shape[1] == 4 and np.load(npy / "0000_gt.npy").shape[1:] == (8, 3)
    assert inference.main(["--model_dir", str(model_dir), "--comm_thre", "0.1", "--max_frames", "1",
                           "--num_workers", "0"]) == 2  # not a Where2comm model
    out = tmp_path / "compare"
    assert compare.main([str(model_dir), "--tag", "vis", "--out", str(out)]) == 0
    assert "[vis]" in (out / "compare.md").read_text()
    assert compare.main([str(model_dir), "--tag", "nosuch", "--out", str(out)]) == 2


def test_pixel_regions_and_region_error_tally() -> None:
    from revqom_plugin.experiments.codec_error import RegionErrorTally
    from revqom_plugin.experiments.regions import BACKGROUND, pixel_regions

    # a 2 m x 1 m car centred at (1.5, -3.0) on a 4 x 4 map of [-4, 4] m (2 m pixels)
    x, y = np.meshgrid([0.5, 2.5], [-3.5, -2.5])
    corners = np.zeros((1, 8, 3))
    corners[0, :, 0] = np.tile(x.ravel(), 2)
    corners[0, :, 1] = np.tile(y.ravel(), 2)
    regions = pixel_regions(corners, ["collab_only"], [-4, -4, -3, 4, 4, 1], (4, 4))
    expected = np.full((4, 4), BACKGROUND, dtype=object)
    expected[0, 2] = expected[0, 3] = "collab_only"  # rows along y from -4, columns along x from -4
    assert (regions == expected).all()
    far = corners + np.array([20.0, 0.0, 0.0])
    assert (pixel_regions(far, ["ego_visible"], [-4, -4, -3, 4, 4, 1], (4, 4)) == BACKGROUND).all()

    features = torch.ones(3, 2, 4, 4)
    restored = features.clone()
    restored[1:, :, 0, 2:] = 0.0  # the collaborators lose the car's pixels entirely
    tally = RegionErrorTally()
    tally.add(features, restored, regions)
    rows = {(r["rows"], r["region"]): r for r in tally.rows()}
    assert rows["collaborators", "collab_only"]["relative_error"] == pytest.approx(1.0)
    assert rows["collaborators", "collab_only"]["pixels"] == 4
    assert rows["collaborators", BACKGROUND]["relative_error"] == 0.0
    assert rows["ego", "collab_only"]["relative_error"] == 0.0
    assert rows["ego", BACKGROUND]["energy_per_pixel"] == pytest.approx(2.0)
    with pytest.raises(ValueError, match="shapes differ"):
        tally.add(features, restored[:, :, :2], regions)


def test_codec_error_tool(trained: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    from revqom_plugin.experiments import codec_error
    from revqom_plugin.opencood.hypes import load_hypes, save_hypes

    model_dir, root = trained
    out = tmp_path / "codec_error.md"
    assert codec_error.main([str(model_dir), "--dataset_dir", str(root / "test"), "--max_frames", "2",
                             "--device", "cpu", "--out", str(out)]) == 0
    rows = codec_error.codec_error_by_region(model_dir, str(root / "test"), max_frames=2, device_name="cpu")
    kinds = {(r["rows"], r["region"]) for r in rows}
    assert {("ego", "background"), ("collaborators", "background")} <= kinds
    assert any(region in {"ego_visible", "collab_only"} for _, region in kinds)  # the sim data has hit counts
    for r in rows:
        assert r["pixels"] > 0 and np.isfinite(r["relative_error"]) and r["relative_error"] >= 0.0
        assert r["energy_per_pixel"] > 0.0
    assert "| collaborators | background |" in out.read_text() and "revqom_model" in capsys.readouterr().out
    raw_dir = tmp_path / "raw"
    raw_dir.mkdir()
    hypes = load_hypes(model_dir / "config.yaml")
    hypes["model"]["args"].pop("compression")
    hypes["model"]["args"].pop("revqom")
    save_hypes(hypes, raw_dir / "config.yaml")
    assert codec_error.main([str(raw_dir), "--device", "cpu"]) == 2
    assert "not a ReVQom model" in capsys.readouterr().err


def test_fusion_weight_tally_splits_the_ego_query_by_region() -> None:
    from revqom_plugin.experiments.fusion_weights import FusionWeightTally
    from revqom_plugin.experiments.regions import BACKGROUND
    from revqom_plugin.fusion.where2comm_attn import AttentionFusion

    fusion = AttentionFusion(2)
    regions = np.full((2, 2), BACKGROUND, dtype=object)
    regions[0, 0] = "collab_only"
    maps = torch.zeros(3, 2, 2, 2)  # ego, a collaborator that sends the car, one that sends nothing
    maps[1, :, 0, 0] = 1.0
    tally = FusionWeightTally()
    tally.add(maps, fusion.weights(maps), regions)  # an empty ego query: every agent weighs 1/3
    car = {r["region"]: r for r in tally.rows()}["collab_only"]
    assert car["pixels"] == 1 and car["ego_weight"] == pytest.approx(1 / 3)
    assert car["sent_weight"] == pytest.approx(1 / 3) and car["unsent_weight"] == pytest.approx(1 / 3)
    assert car["collaborator_majority"] == 0.0 and car["ego_norm"] == 0.0
    assert car["sent_norm"] == pytest.approx(2 ** 0.5)

    maps[0, :, 0, 0] = 2.0  # a bright ego background, the collaborator's car in its direction but weaker:
    maps[1, :, 0, 0] = 1.5  # the ego's own score 8 / sqrt 2 beats the collaborator's 6 / sqrt 2
    tally = FusionWeightTally()
    tally.add(maps, fusion.weights(maps), regions)
    car = {r["region"]: r for r in tally.rows()}["collab_only"]
    assert car["ego_weight"] > 0.5 > car["sent_weight"] > 0 and car["collaborator_majority"] == 0.0
    maps[1, :, 0, 0] = 4.0  # a collaborator vector twice the ego's length along it takes the pixel
    tally = FusionWeightTally()
    tally.add(maps, fusion.weights(maps), regions)
    car = {r["region"]: r for r in tally.rows()}["collab_only"]
    assert car["sent_weight"] > 0.99 and car["collaborator_majority"] == 1.0
    with pytest.raises(ValueError, match="shapes differ"):
        tally.add(maps, fusion.weights(maps)[:2], regions)


def test_fusion_weights_tool(trained: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    from support.opv2v import tiny_where2comm_hypes

    from revqom_plugin.experiments import fusion_weights
    from revqom_plugin.opencood import train
    from revqom_plugin.opencood.hypes import save_hypes

    revqom_dir, root = trained
    hypes = tiny_where2comm_hypes(root, multi_scale=False, revqom=False)
    hypes["train_params"]["batch_size"] = 1
    save_hypes(hypes, tmp_path / "where2comm.yaml")
    model_dir = tmp_path / "where2comm"
    assert train.main(["--hypes_yaml", str(tmp_path / "where2comm.yaml"), "--out", str(model_dir), "--epochs", "1",
                       "--max_batches", "1", "--num_workers", "0", "--device", "cpu", "--no_validation"]) == 0
    out = tmp_path / "weights.md"
    assert fusion_weights.main([str(model_dir), "--dataset_dir", str(root / "test"), "--max_frames", "2",
                                "--comm_thre", "0", "--device", "cpu", "--out", str(out)]) == 0
    rows = {r["region"]: r for r in fusion_weights.fusion_weights_by_region(
        model_dir, str(root / "test"), max_frames=2, device_name="cpu", comm_thre=0.0)}
    assert "background" in rows and any(region in rows for region in ("ego_visible", "collab_only"))
    for r in rows.values():  # each pixel's weights sum to one over the agents
        assert r["ego_weight"] + r["sent_weight"] + r["unsent_weight"] == pytest.approx(1.0, abs=1e-4)
        assert r["pixels"] > 0 and r["ego_norm"] >= 0.0
    assert "| background |" in out.read_text() and "threshold 0" in capsys.readouterr().out
    assert fusion_weights.main([str(revqom_dir), "--device", "cpu"]) == 2  # F-Cooper: no attention fusion
    assert "not a Where2comm model" in capsys.readouterr().err
    assert fusion_weights.main([str(revqom_dir), "--comm_thre", "0.1", "--device", "cpu"]) == 2
    assert "applies to Where2comm models" in capsys.readouterr().err
