"""Demo figures: stage-1 code maps with usage percentages and the BEV detection picture."""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import pytest
import torch

pytest.importorskip("opencood")
pytest.importorskip("matplotlib")

from revqom_plugin.experiments.figures import write_demo_figures  # noqa: E402
from revqom_plugin.opencood.shims import apply_compat_shims  # noqa: E402
from revqom_plugin.plots import (  # noqa: E402
    bev_detection_figure,
    code_colormap,
    code_share_percent,
    codebook_assignment_figure,
)

PNG = b"\x89PNG\r\n\x1a\n"


def test_code_share_percent_matches_a_hand_count() -> None:
    codes = np.array([[0, 0, 1], [3, 0, 1]])  # 3 x code 0, 2 x code 1, 1 x code 3 of 6 pixels
    np.testing.assert_allclose(code_share_percent(codes, 4), [50.0, 100 / 3, 0.0, 100 / 6])
    np.testing.assert_allclose(code_share_percent(torch.tensor(codes), 5).sum(), 100.0)
    with pytest.raises(ValueError, match="outside"):
        code_share_percent(codes, 3)


def test_colormap_is_discrete_with_light_blue_code_zero() -> None:
    from matplotlib.colors import to_hex

    for k in (4, 16, 64, 256):
        cmap = code_colormap(k)
        assert cmap.N == k and to_hex(cmap(0)) == "#a6cee3"
        assert len({to_hex(cmap(i)) for i in range(k)}) == k


def test_building_blocks_write_pngs(tmp_path: Path) -> None:
    apply_compat_shims()
    from opencood.utils.box_utils import boxes_to_corners_3d

    rng = np.random.default_rng(0)
    path = codebook_assignment_figure(rng.integers(0, 16, (32, 48)), torch.zeros(32, 48, dtype=torch.long), 16,
                                      tmp_path / "codes.png")
    assert path.read_bytes()[:8] == PNG and path.stat().st_size > 5000
    with pytest.raises(ValueError, match=r"\[H, W\]"):
        codebook_assignment_figure(np.zeros((2, 4, 4), int), np.zeros((4, 4), int), 4, tmp_path / "bad.png")
    boxes = torch.tensor([[5.0, 0.0, 0.0, 1.5, 2.0, 4.0, 0.3], [-8.0, 6.0, 0.0, 1.5, 2.0, 4.0, 0.0]])
    gt = boxes_to_corners_3d(boxes, order="hwl")
    points = rng.uniform(-20, 20, (2000, 4))
    path = bev_detection_figure(points, gt.numpy(), gt[:1].numpy() + 0.3, tmp_path / "bev.png", "test",
                                lidar_range=(-25.6, -25.6, 25.6, 25.6))
    assert path.read_bytes()[:8] == PNG and path.stat().st_size > 5000
    assert bev_detection_figure(points, gt.numpy(), None, tmp_path / "bev_none.png").stat().st_size > 5000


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
    assert sim_main(["--preset", "ci", "--out", str(root), "--no-progress"]) == 0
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
