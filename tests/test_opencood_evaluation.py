"""Evaluation on the installed OpenCOOD (opencoodx here): OpenCOOD's eval.yaml, no silent NaN,
the RSU never the ego, and OpenCOOD's own tools through ``revqom-opencood``."""

from __future__ import annotations

import copy
import json
import math
from pathlib import Path

import pytest

opencood = pytest.importorskip("opencood")
pytest.importorskip("open3d")

from revqom_plugin.opencood import inference, train  # noqa: E402
from revqom_plugin.opencood.hypes import load_hypes, save_hypes  # noqa: E402
from revqom_plugin.opencood.inference import EvaluationError  # noqa: E402
from revqom_plugin.sim.cli import main as make_data  # noqa: E402

from support.launcher import train_then_infer  # noqa: E402
from support.opv2v import tiny_hypes  # noqa: E402

FAST = ["--epochs", "1", "--max_batches", "1", "--num_workers", "0", "--device", "cpu", "--no_validation"]


def strict_json(path: Path) -> dict:
    """A JSON file that must hold no NaN / Infinity (invalid JSON)."""
    def refuse(constant: str) -> None:
        raise AssertionError(f"{path} holds {constant}")

    return json.loads(path.read_text(), parse_constant=refuse)


@pytest.fixture(scope="module")
def rsu_minus_one(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """The ``ci`` synthetic data with the RSU named ``-1`` (V2XSet style), and a ReVQom
    F-Cooper trained one step on it: (data root, model dir)."""
    base = tmp_path_factory.mktemp("rsu_minus_one")
    data = base / "data"
    assert make_data(["--preset", "ci", "--out", str(data), "--rsu_negative_id", "--no_progress",
                      "--workers", "1"]) == 0
    hypes = copy.deepcopy(tiny_hypes("point_pillar_fcooper", data))
    hypes["validate_dir"] = str(data / "test")
    hypes["train_params"]["batch_size"] = 1
    hypes["model"]["args"]["compression"] = "revqom"
    hypes["model"]["args"]["revqom"] = {"codebook_size": 16, "num_stages": 2}
    save_hypes(hypes, base / "hypes.yaml")
    model_dir = base / "model"
    assert train.main(["--hypes_yaml", str(base / "hypes.yaml"), "--out", str(model_dir), *FAST]) == 0
    return data, model_dir


def test_rsu_folder_minus_one_gives_the_cav_as_ego_and_finite_ap(rsu_minus_one: tuple[Path, Path]) -> None:
    data, model_dir = rsu_minus_one
    scenario = next((data / "test").iterdir())
    assert sorted(p.name for p in scenario.iterdir())[0] == "-1"  # it sorts first
    summary = inference.evaluate(str(model_dir), num_workers=0, device_name="cpu")
    assert summary["num_gt_ego_visible"] + summary["num_gt_collab_only"] > 0
    assert all(math.isfinite(summary[k]) for k in ("ap30", "ap50", "ap70", "ap30_per_frame"))
    assert summary["transmitting_agent_frames"] > 0 and summary["bytes_per_agent_frame"] > 0


def test_eval_yaml_is_opencoods_with_our_keys_beside(rsu_minus_one: tuple[Path, Path]) -> None:
    _, model_dir = rsu_minus_one
    summary = inference.evaluate(str(model_dir), num_workers=0, device_name="cpu", tag="format")
    written = load_hypes(model_dir / "eval_format.yaml")
    assert list(written)[:8] == ["ap30", "ap_30", "ap_50", "ap_70", "mpre_50", "mrec_50", "mpre_70", "mrec_70"]
    assert written["ap30"] == written["ap_30"] == pytest.approx(summary["ap30_per_frame"])  # OpenCOOD's order
    assert written["ap_50"] == pytest.approx(summary["ap50_per_frame"])
    assert written["ap50_global_sort"] == pytest.approx(summary["ap50"])
    assert {"bits_per_pixel", "bytes_per_agent_frame", "compression_ratio", "ap50_collab_only"} <= set(written)
    assert "ap50" not in written  # ours is called ap50_global_sort there, OpenCOOD's ap_50
    assert strict_json(model_dir / "eval_summary_format.json")["ap50"] == pytest.approx(summary["ap50"])


def test_score_threshold_sets_which_boxes_are_kept_and_is_recorded(rsu_minus_one: tuple[Path, Path]) -> None:
    _, model_dir = rsu_minus_one
    kept = {}
    for threshold in (0.01, 0.5):
        summary = inference.evaluate(str(model_dir), max_frames=2, num_workers=0, device_name="cpu",
                                     tag=f"score{threshold:g}", score_threshold=threshold)
        assert summary["score_threshold"] == threshold
        frames = inference.read_frame_matches(model_dir / f"eval_frames_score{threshold:g}.json.gz")["all"][0.5]
        scores = [score for frame in frames for score in frame[2]]
        assert all(score >= threshold for score in scores)
        kept[threshold] = len(scores)
    assert kept[0.01] > kept[0.5]
    assert inference.main(["--model_dir", str(model_dir), "--score_threshold", "1.5", "--max_frames", "1",
                           "--num_workers", "0"]) == 2


def test_no_ground_truth_is_an_error_naming_the_likely_cause(rsu_minus_one: tuple[Path, Path],
                                                              tmp_path: Path) -> None:
    _, model_dir = rsu_minus_one
    elsewhere = tmp_path / "model"
    elsewhere.mkdir()
    hypes = load_hypes(model_dir / "config.yaml")
    hypes["postprocess"]["gt_range"] = [500.0, 500.0, -3.0, 600.0, 600.0, 1.0]  # no box there
    save_hypes(hypes, elsewhere / "config.yaml")
    (elsewhere / "net_epoch1.pth").write_bytes((model_dir / "net_epoch1.pth").read_bytes())
    with pytest.raises(EvaluationError, match=r"no ground-truth box.*ego.*range"):
        inference.evaluate(str(elsewhere), max_frames=2, num_workers=0, device_name="cpu")
    assert not (elsewhere / "eval_summary.json").exists()  # nothing written


def test_opencood_own_tools_through_the_launcher(rsu_minus_one: tuple[Path, Path], tmp_path: Path) -> None:
    """opencoodx's own train.py and inference.py, unmodified, with `compression: revqom`."""
    data, trained = rsu_minus_one
    hypes = load_hypes(trained / "config.yaml")
    hypes["train_params"]["epoches"] = 1
    model_dir = tmp_path / "model"
    model_dir.mkdir()
    save_hypes(hypes, model_dir / "config.yaml")  # OpenCOOD's train.py --model_dir reads it
    results = train_then_infer(Path(opencood.__file__).parent / "tools", model_dir / "config.yaml", model_dir)
    assert {"ap30", "ap_50", "ap_70", "mpre_50"} <= set(results) and math.isfinite(results["ap_50"])
    assert results["codec"] == "revqom" and results["K"] == 16 and results["bytes_per_agent_frame"] > 0
    assert results["compression_ratio"] > 100


def test_launcher_usage_errors(capsys: pytest.CaptureFixture) -> None:
    from revqom_plugin.opencood.launcher import main

    assert main([]) == 2 and "usage" in capsys.readouterr().out
    assert main(["/no/such/script.py"]) == 2 and "no such script" in capsys.readouterr().err
