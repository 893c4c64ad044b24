"""The plug-in on OpenCOOD main: main's own hypes files and tools (opt-in, see below).

OpenCOOD main is not on PyPI and its license forbids redistributing it, so it cannot be
installed in CI. Fetch its source into a folder outside this repository and run

    REVQOM_OPENCOOD_SRC=/path/to/OpenCOOD make test-opencood-main

which installs it into ``.venv-opencood-main`` as docs/opencood.md describes and runs this
file there. Without ``REVQOM_OPENCOOD_SRC``, or when the ``opencood`` that imports is not
the one in that folder, every test here is skipped.

What it checks, with main's own hypes files edited as text as a user would (``compression:
revqom``, the data folders, a 128 x 128 grid, so V2VNet's ConvGRU map of 32 x 32, batch
size 1): every supported model builds
(main's own class), trains one step with our trainer, evaluates with finite AP and
measured bytes; the codec is on the path of each (the task loss reaches every codec
parameter, zeroing its output changes the head's); and OpenCOOD's own ``train.py`` and
``inference.py`` run through ``revqom-opencood``.
"""

from __future__ import annotations

import json
import math
import os
import re
from pathlib import Path

import pytest

SOURCE = os.environ.get("REVQOM_OPENCOOD_SRC", "")

if not SOURCE:
    pytest.skip("REVQOM_OPENCOOD_SRC is not set (OpenCOOD main's source)", allow_module_level=True)
opencood = pytest.importorskip("opencood")
if Path(opencood.__file__).resolve().parents[1] != Path(SOURCE).resolve():
    pytest.skip(f"the opencood that imports ({opencood.__file__}) is not the one in {SOURCE}",
                allow_module_level=True)

from support.codec_path import assert_codec_on_path  # noqa: E402
from support.launcher import train_then_infer  # noqa: E402

from revqom_plugin.opencood import inference, train  # noqa: E402
from revqom_plugin.opencood.hypes import load_hypes  # noqa: E402
from revqom_plugin.opencood.models import resolve_model  # noqa: E402
from revqom_plugin.sim.cli import main as make_data  # noqa: E402

#: main's hypes file -> model.core_method
MAIN_HYPES = {
    "point_pillar_cobevt.yaml": "point_pillar_cobevt",
    "point_pillar_v2xvit.yaml": "point_pillar_transformer",
    "point_pillar_where2comm.yaml": "point_pillar_where2comm",
    "point_pillar_intermediate_fusion.yaml": "point_pillar_intermediate",
    "point_pillar_fcooper.yaml": "point_pillar_fcooper",
    "point_pillar_v2vnet.yaml": "point_pillar_v2vnet",
}
#: 128 x 128 pillars of 0.4 m
SMALL_RANGE = "[-25.6, -25.6, -3, 25.6, 25.6, 1]"
FAST = ["--epochs", "1", "--max_batches", "1", "--num_workers", "0", "--device", "cpu", "--no_validation"]


@pytest.fixture(scope="module")
def data(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("synthetic_opv2v")
    assert make_data(["--preset", "ci", "--out", str(out), "--no_progress", "--workers", "1"]) == 0
    return out


def edited_hypes(name: str, data: Path, folder: Path) -> Path:
    """Main's shipped hypes file with ``compression: revqom`` and the small grid, edited as text."""
    text = (Path(SOURCE) / "opencood" / "hypes_yaml" / name).read_text()
    text, compressions = re.subn(r"compression: *0\b", "compression: revqom", text)
    assert compressions >= 1, f"{name} has no 'compression: 0' line"
    text = re.sub(r"^root_dir: .*$", f"root_dir: '{data / 'train'}'", text, flags=re.M)
    text = re.sub(r"^validate_dir: .*$", f"validate_dir: '{data / 'test'}'", text, flags=re.M)
    text = re.sub(r"cav_lidar_range: &cav_lidar \[[^\]]*\]", f"cav_lidar_range: &cav_lidar {SMALL_RANGE}", text)
    text = re.sub(r"batch_size: &batch_size \d+", "batch_size: &batch_size 1", text)
    text = re.sub(r"(conv_gru:\s*\n\s*H:) *\d+(\s*\n\s*W:) *\d+", r"\1 32\2 32", text)  # V2VNet's map size
    path = folder / name
    path.write_text(text)
    return path


@pytest.mark.parametrize("name", sorted(MAIN_HYPES))
def test_main_hypes_train_and_evaluate_with_the_codec(name: str, data: Path, tmp_path: Path) -> None:
    path = edited_hypes(name, data, tmp_path)
    hypes = load_hypes(path)
    assert hypes["model"]["core_method"] == MAIN_HYPES[name]
    assert resolve_model(MAIN_HYPES[name]) == "installed", "OpenCOOD main's own class is used"
    model_dir = tmp_path / "model"
    assert train.main(["--hypes_yaml", str(path), "--out", str(model_dir), *FAST]) == 0
    summary = inference.evaluate(str(model_dir), max_frames=2, num_workers=0, device_name="cpu")
    for key in ("ap30", "ap50", "ap70", "ap30_per_frame"):
        assert math.isfinite(summary[key]), (key, summary[key])
    assert summary["codec"] == "revqom" and summary["bytes_per_agent_frame"] > 0
    assert summary["compression_ratio"] > 100
    eval_yaml = load_hypes(model_dir / "eval.yaml")
    assert {"ap30", "ap_50", "ap_70", "mpre_50", "mrec_50", "ap50_global_sort", "bytes_per_agent_frame"} <= set(eval_yaml)


@pytest.mark.parametrize("name", sorted(MAIN_HYPES))
def test_the_codec_is_on_the_path_of_main_models(name: str, data: Path, tmp_path: Path) -> None:
    assert_codec_on_path(load_hypes(edited_hypes(name, data, tmp_path)))


def test_opencood_own_train_and_inference_through_the_launcher(data: Path, tmp_path: Path) -> None:
    path = edited_hypes("point_pillar_cobevt.yaml", data, tmp_path)
    hypes_text = path.read_text().replace("epoches: &epoches 90", "epoches: &epoches 1")
    path.write_text(hypes_text)
    model_dir = tmp_path / "model"
    model_dir.mkdir()
    (model_dir / "config.yaml").write_text(hypes_text)  # OpenCOOD's train.py --model_dir reads it
    results = train_then_infer(Path(SOURCE) / "opencood" / "tools", path, model_dir)
    assert {"ap30", "ap_50", "ap_70"} <= set(results) and all(math.isfinite(results[k]) for k in ("ap30", "ap_50"))
    assert results["codec"] == "revqom" and results["bytes_per_agent_frame"] > 0
    print(json.dumps({k: results[k] for k in ("ap30", "ap_50", "ap_70", "bytes_per_agent_frame", "K", "n_q")}))
