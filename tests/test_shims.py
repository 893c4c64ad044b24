"""revqom_plugin.opencood.shims: each shim's trigger and effect, detection, idempotence."""

from __future__ import annotations

import importlib
import math
import subprocess
import sys
import types
from pathlib import Path

import numpy as np
import pytest
import torch


opencood = pytest.importorskip("opencood")

from revqom_plugin.opencood.shims import apply_compat_shims, box_overlaps, numpy_aliases, rsu_ego_order, safe_yaml  # noqa: E402
from revqom_plugin.opencood.shims.common import MARKER  # noqa: E402

SHIPPED_HYPES = Path(opencood.__file__).parent / "hypes_yaml"

LISTED_MODULES = [
    "opencood.tools.train_utils",
    "opencood.data_utils.datasets",
    "opencood.data_utils.post_processor",
    "opencood.utils.eval_utils",
    "opencood.models.point_pillar_intermediate",
    "opencood.models.point_pillar_fcooper",
    "opencood.models.point_pillar_v2vnet",
    "opencood.loss.point_pillar_loss",
]


@pytest.fixture(scope="module", autouse=True)
def _shims() -> list[str]:
    return apply_compat_shims()


def _shipped_hypes(name: str = "point_pillar_intermediate_fusion.yaml") -> dict:
    from opencood.hypes_yaml.yaml_utils import load_yaml

    return load_yaml(str(SHIPPED_HYPES / name))





def test_detection_matches_this_environment(_shims: list[str]) -> None:
    import matplotlib.cm

    utils_dir = Path(opencood.__file__).parent / "utils"
    compiled = any(p.suffix in (".so", ".pyd") for p in utils_dir.glob("box_overlaps*"))
    cmap_fn = getattr(matplotlib.cm, "get_cmap", None)
    cmap_removed = cmap_fn is None or getattr(cmap_fn, MARKER, False)
    aliases_removed = not hasattr(np, "int") or not hasattr(np, "Inf")
    full_loader = "yaml.Loader" in (Path(opencood.__file__).parent / "hypes_yaml" / "yaml_utils.py").read_text()
    base_source = (Path(opencood.__file__).parent / "data_utils" / "datasets" / "basedataset.py").read_text()
    rsu_first = "int(cav_list[0]) < 0" not in base_source
    expected = [name for name, needed in [("box_overlaps", not compiled),
                                          ("matplotlib_cm_get_cmap", cmap_removed),
                                          ("numpy_aliases", aliases_removed),
                                          ("safe_yaml", full_loader),
                                          ("rsu_ego_order", rsu_first)] if needed]
    assert _shims == expected


@pytest.mark.filterwarnings("ignore::FutureWarning")  # getattr(np, "object") warns
def test_nothing_patched_when_features_present(monkeypatch: pytest.MonkeyPatch) -> None:
    """What OpenCOOD main with a compiled extension and old-enough libraries looks like."""
    import matplotlib.cm

    compiled = types.ModuleType(box_overlaps.MODULE)
    monkeypatch.setitem(sys.modules, box_overlaps.MODULE, compiled)
    real_like = lambda name=None, lut=None: None  # noqa: E731
    monkeypatch.setattr(matplotlib.cm, "get_cmap", real_like, raising=False)
    for alias, value in numpy_aliases.REMOVED_NUMPY_ALIASES.items():
        monkeypatch.setattr(np, alias, value(), raising=False)
    from opencood.hypes_yaml import yaml_utils

    def safe_load_yaml(file, opt=None):  # an OpenCOOD whose loader is already safe
        return None

    monkeypatch.setattr(yaml_utils, "load_yaml", safe_load_yaml)
    from opencood.data_utils.datasets.basedataset import BaseDataset

    def main_like_init(self, params, visualize, train=True):  # OpenCOOD main orders the RSU itself
        cav_list = sorted(params)
        if int(cav_list[0]) < 0:
            cav_list = cav_list[1:] + [cav_list[0]]

    monkeypatch.setattr(BaseDataset, "__init__", main_like_init)
    assert apply_compat_shims() == []
    assert sys.modules[box_overlaps.MODULE] is compiled
    assert matplotlib.cm.get_cmap is real_like


def test_no_opencood_no_shims(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None)
    assert apply_compat_shims() == []


def test_idempotent() -> None:
    import matplotlib.cm

    first = apply_compat_shims()
    module, cmap = sys.modules.get(box_overlaps.MODULE), getattr(matplotlib.cm, "get_cmap", None)
    proxy = numpy_aliases._PROXY
    for _ in range(3):
        assert apply_compat_shims() == first
    assert sys.modules.get(box_overlaps.MODULE) is module
    assert getattr(matplotlib.cm, "get_cmap", None) is cmap
    assert numpy_aliases._PROXY is proxy
    assert sum(bool(getattr(f, MARKER, False)) for f in sys.meta_path) == (
        1 if "numpy_aliases" in first else 0)


@pytest.mark.parametrize("module_name", LISTED_MODULES)
def test_listed_modules_import(module_name: str) -> None:
    importlib.import_module(module_name)


# --------------------------------------------------------------------------- shim 1


def _reference_overlaps(boxes: np.ndarray, query: np.ndarray) -> np.ndarray:
    """Brute-force transcription of box_overlaps.pyx as its Cython-3 C code evaluates it."""
    f32 = np.float32
    out = np.zeros((len(boxes), len(query)), dtype=np.float32)
    for k, q in enumerate(query):
        area_q = f32((float(q[2] - q[0]) + 1.0) * (float(q[3] - q[1]) + 1.0))
        for n, b in enumerate(boxes):
            iw = f32(float(min(b[2], q[2]) - max(b[0], q[0])) + 1.0)
            if iw > 0:
                ih = f32(float(min(b[3], q[3]) - max(b[1], q[1])) + 1.0)
                if ih > 0:
                    inter = iw * ih
                    ua = f32((float(b[2] - b[0]) + 1.0) * (float(b[3] - b[1]) + 1.0)
                             + float(area_q) - float(inter))
                    out[n, k] = inter / ua
    return out


def _random_boxes(rng: np.random.Generator, m: int, integer: bool) -> np.ndarray:
    xy = rng.uniform(-20.0, 20.0, (m, 2))
    wh = rng.uniform(-1.5, 10.0, (m, 2))  # some degenerate (x2 < x1) boxes too
    b = np.concatenate([xy, xy + wh], 1)
    return (np.round(b) if integer else b).astype(np.float32)


def test_bbox_overlaps_matches_bruteforce() -> None:
    from opencood.data_utils.post_processor import voxel_postprocessor
    from opencood.utils.box_overlaps import bbox_overlaps

    assert voxel_postprocessor.bbox_overlaps is bbox_overlaps
    rng = np.random.default_rng(0)
    hits = 0
    for trial in range(40):
        n, k = rng.integers(0, 30, 2)
        boxes = _random_boxes(rng, n, integer=trial % 2 == 0)
        query = _random_boxes(rng, k, integer=trial % 3 == 0)
        got = bbox_overlaps(boxes, query)
        want = _reference_overlaps(boxes, query)
        assert got.dtype == np.float32 and got.shape == (n, k)
        np.testing.assert_array_equal(got, want)
        hits += int((want > 0).sum())
    assert hits > 200


def test_bbox_overlaps_plus_one_convention_and_checks() -> None:
    from opencood.utils.box_overlaps import bbox_overlaps

    a = np.array([[0, 0, 9, 9]], dtype=np.float32)  # 10 x 10 "pixels"
    q = np.array([[0, 0, 9, 9], [5, 0, 14, 9], [9, 0, 18, 9], [10, 0, 19, 9], [2, 2, 3, 3, ]],
                 dtype=np.float32)
    got = bbox_overlaps(a, q)[0]
    np.testing.assert_allclose(got, [1.0, 50 / 150, 10 / 190, 0.0, 4 / 100], rtol=1e-6)
    # extra columns are ignored, as in the .pyx
    np.testing.assert_array_equal(bbox_overlaps(np.hstack([a, a]), q), bbox_overlaps(a, q))
    assert bbox_overlaps(np.zeros((0, 4), np.float32), q).shape == (0, 5)
    with pytest.raises(ValueError, match="dtype"):
        bbox_overlaps(a.astype(np.float64), q)
    with pytest.raises(ValueError, match="dimensions"):
        bbox_overlaps(a[0], q)
    with pytest.raises(TypeError):
        bbox_overlaps(a.tolist(), q)


@pytest.mark.slow
def test_bbox_overlaps_bit_identical_to_compiled_pyx(tmp_path: Path) -> None:
    """Compiles the shipped .pyx into tmp_path (needs Cython and a C compiler)."""
    pytest.importorskip("Cython")
    from opencood.utils.box_overlaps import bbox_intersections, bbox_overlaps

    src = Path(opencood.__file__).parent / "utils" / "box_overlaps.pyx"
    (tmp_path / "ref_box_overlaps.pyx").write_text(src.read_text())
    (tmp_path / "setup.py").write_text(
        "from setuptools import setup\nfrom Cython.Build import cythonize\nimport numpy\n"
        "setup(ext_modules=cythonize('ref_box_overlaps.pyx', quiet=True),"
        " include_dirs=[numpy.get_include()])\n")
    build = subprocess.run([sys.executable, "setup.py", "build_ext", "--inplace", "-q"],
                           cwd=tmp_path, capture_output=True, text=True)
    if build.returncode != 0:
        pytest.skip(f"cannot compile the .pyx here: {build.stderr[-300:]}")
    sys.path.insert(0, str(tmp_path))
    try:
        ref = importlib.import_module("ref_box_overlaps")
    finally:
        sys.path.remove(str(tmp_path))
    rng = np.random.default_rng(1)
    for trial in range(500):
        n, k = rng.integers(0, 40, 2)
        scale = np.float32(rng.choice([0.1, 1.0, 30.0]))
        boxes = _random_boxes(rng, n, integer=trial % 2 == 0) * scale
        query = _random_boxes(rng, k, integer=trial % 3 == 0) * scale
        np.testing.assert_array_equal(bbox_overlaps(boxes, query), ref.bbox_overlaps(boxes, query))
        np.testing.assert_array_equal(bbox_intersections(boxes, query),
                                      ref.bbox_intersections(boxes, query))


# --------------------------------------------------------------------------- shim 2


def test_get_cmap_returns_colormaps() -> None:
    import matplotlib
    import matplotlib.cm
    from matplotlib.colors import Colormap

    cmap = matplotlib.cm.get_cmap("plasma")
    assert isinstance(cmap, Colormap) and cmap.N == 256 and np.asarray(cmap.colors).shape == (256, 3)
    assert matplotlib.cm.get_cmap("plasma", 8).N == 8
    assert matplotlib.cm.get_cmap().name == matplotlib.rcParams["image.cmap"]
    assert matplotlib.cm.get_cmap(cmap) is cmap
    with pytest.raises(ValueError):
        matplotlib.cm.get_cmap("no-such-colormap")
    from opencood.visualization import vis_utils

    assert vis_utils.VIRIDIS.shape == (256, 3)


# --------------------------------------------------------------------------- shim 3


def test_numpy_aliases_only_in_affected_modules() -> None:
    from opencood.utils import pcd_utils

    assert pcd_utils.np is not np and pcd_utils.np.Inf == math.inf and pcd_utils.np.int is int
    assert pcd_utils.np.zeros is np.zeros and pcd_utils.np.ndarray is np.ndarray
    assert "Inf" not in vars(np) and "int" not in vars(np)  # numpy itself untouched
    out = pcd_utils.downsample_lidar_minimum([np.ones((5, 4)), np.ones((3, 4))])
    assert [p.shape for p in out] == [(3, 4), (3, 4)]


def test_numpy_aliases_backbone_with_fractional_upsample() -> None:
    from opencood.models.sub_modules.base_bev_backbone import BaseBEVBackbone

    cfg = {"layer_nums": [1], "layer_strides": [1], "num_filters": [8],
           "upsample_strides": [0.5], "num_upsample_filter": [4]}
    net = BaseBEVBackbone(cfg, 3)  # np.round(1 / 0.5).astype(np.int)
    out = net({"spatial_features": torch.zeros(1, 3, 8, 8)})["spatial_features_2d"]
    assert out.shape == (1, 4, 4, 4)


def test_numpy_aliases_patch_modules_imported_later(monkeypatch: pytest.MonkeyPatch) -> None:
    name = "opencood.data_utils.pre_processor.bev_preprocessor"
    monkeypatch.delitem(sys.modules, name, raising=False)
    fresh = importlib.import_module(name)
    assert fresh.np is numpy_aliases._PROXY
    assert fresh.__loader__.get_source(name)  # the wrapped loader still serves sources


# --------------------------------------------------------------------------- wrappers




def test_safe_yaml_is_what_the_datasets_call(_shims: list[str]) -> None:
    from opencood.data_utils.datasets import basedataset, intermediate_fusion_dataset
    from opencood.hypes_yaml import yaml_utils

    if "safe_yaml" not in _shims:
        pytest.skip("the installed OpenCOOD loads yaml safely")
    assert basedataset.load_yaml is safe_yaml.safe_load_yaml
    assert intermediate_fusion_dataset.load_yaml is safe_yaml.safe_load_yaml
    assert yaml_utils.load_yaml is not safe_yaml.safe_load_yaml  # OpenCOOD's tools keep theirs


def test_safe_yaml_reads_opencood_floats_and_runs_the_named_parser(tmp_path: Path) -> None:
    import yaml
    from opencood.hypes_yaml import yaml_utils

    apply_compat_shims()
    load_yaml = safe_yaml.safe_load_yaml
    frame = tmp_path / "000068.yaml"
    frame.write_text("lr: 1e-3\nspeed: 17.5\nids: {1000: 53, -1: 0}\npose: [1, 2.5, -3e2]\nname: car\n")
    resolvers = len(yaml.Loader.yaml_implicit_resolvers["1"])
    for _ in range(3):
        loaded = load_yaml(str(frame))
    assert loaded == {"lr": 1e-3, "speed": 17.5, "ids": {1000: 53, -1: 0}, "pose": [1, 2.5, -300.0], "name": "car"}
    assert isinstance(loaded["lr"], float) and isinstance(loaded["pose"][0], int)
    assert len(yaml.Loader.yaml_implicit_resolvers["1"]) == resolvers  # the global loader is left alone
    shipped = SHIPPED_HYPES / "point_pillar_intermediate_fusion.yaml"
    hypes = load_yaml(str(shipped))
    assert hypes["postprocess"]["anchor_args"]["W"] > 0  # load_point_pillar_params ran
    reference = yaml_utils.load_yaml(str(shipped))
    assert hypes.keys() == reference.keys() and hypes["postprocess"] == reference["postprocess"]


def test_safe_yaml_refuses_python_tags_and_unknown_parsers(tmp_path: Path) -> None:
    import yaml

    marker = tmp_path / "ran"
    tagged = tmp_path / "tagged.yaml"
    tagged.write_text(f"x: !!python/object/apply:pathlib.Path.touch [!!python/object/apply:pathlib.Path ['{marker}']]\n")
    with pytest.raises(yaml.constructor.ConstructorError):
        safe_yaml.safe_load_yaml(str(tagged))
    assert not marker.exists()
    parser = tmp_path / "parser.yaml"
    parser.write_text("yaml_parser: \"__import__('os').getcwd\"\n")
    with pytest.raises(ValueError, match="yaml_parser"):
        safe_yaml.safe_load_yaml(str(parser))



def test_rsu_ego_order_follows_main() -> None:
    assert rsu_ego_order.main_agent_order(["-1", "1000", "1001"]) == ["1000", "1001", "-1"]
    assert rsu_ego_order.main_agent_order(["1000", "1001", "9000"]) == ["1000", "1001", "9000"]
    assert rsu_ego_order.main_agent_order(["-12"]) == ["-12"] and rsu_ego_order.main_agent_order([]) == []


def test_rsu_ego_order_makes_the_first_cav_the_ego(tmp_path: Path) -> None:
    """V2XSet naming: the RSU folder -1 sorts first; as on main, a CAV is the ego, the RSU comes last."""
    from opencood.data_utils.datasets import build_dataset
    from support.opv2v import tiny_hypes, write_tiny_opv2v

    write_tiny_opv2v(tmp_path, "train", scenarios=1, frames=1, cavs=3, seed=0)
    scenario = next((tmp_path / "train").iterdir())
    (scenario / sorted(p.name for p in scenario.iterdir())[-1]).rename(scenario / "-1")  # the last agent: an RSU id
    hypes = tiny_hypes("point_pillar_intermediate", tmp_path)
    configured = (hypes.get("train_params") or {}).get("max_cav", 7)  # opencoodx's default: 7
    dataset = build_dataset(hypes, visualize=False, train=True)
    database = dataset.scenario_database[0]
    assert list(database)[-1] == "-1" and database["-1"]["ego"] is False
    assert database[next(iter(database))]["ego"] is True and sum(c["ego"] for c in database.values()) == 1
    hypes["train_params"]["max_cav"] = 2  # main keeps the first max_cav agents of its order: the RSU goes
    database = build_dataset(hypes, visualize=False, train=True).scenario_database[0]
    assert "-1" not in database and len(database) == 2 and dataset.max_cav == configured  # the real limit is back
