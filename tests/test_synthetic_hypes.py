"""Every hypes_yaml/synthetic/ file loads and builds; the ReVQom files have the K and bpp they are named for."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

pytest.importorskip("opencood")

from revqom_plugin.opencood.builder import build_model  # noqa: E402
from revqom_plugin.opencood.shims import apply_compat_shims  # noqa: E402
from revqom_plugin.opencood.config import revqom_settings, uses_revqom  # noqa: E402
from revqom_plugin.opencood.hypes import load_hypes  # noqa: E402
from revqom_plugin.formats.yaml_files import load_yaml_file  # noqa: E402

SYNTHETIC = Path(__file__).resolve().parents[1] / "hypes_yaml" / "synthetic"
FILES = sorted(SYNTHETIC.glob("*.yaml"))
EXPECTED = {
    "point_pillar_cobevt", "point_pillar_fcooper", "point_pillar_intermediate", "point_pillar_where2comm",
    "point_pillar_no_collaboration", "point_pillar_late_fusion",
    *(f"point_pillar_cobevt_revqom_k{k}" for k in (4, 16, 64, 256, 1024)),
    "point_pillar_transformer", "point_pillar_transformer_revqom_k64",
}


def test_all_expected_files_exist() -> None:
    assert {f.stem for f in FILES} == EXPECTED


@pytest.mark.parametrize("path", FILES, ids=lambda p: p.stem)
def test_loads_and_builds(path: Path) -> None:
    apply_compat_shims()
    hypes = load_hypes(path)
    assert hypes["name"] == f"synthetic_{path.stem}"
    assert hypes["root_dir"] == "data/synthetic_opv2v/train"
    assert hypes["validate_dir"] == "data/synthetic_opv2v/validate"
    # one grid for every file: 128 x 128 pillars of 0.5 m over +-32 m
    anchors = hypes["postprocess"]["anchor_args"]
    assert anchors["W"] == anchors["H"] == 128
    assert hypes["preprocess"]["cav_lidar_range"] == [-32, -32, -3, 32, 32, 1]
    assert hypes["postprocess"]["gt_range"] == hypes["preprocess"]["cav_lidar_range"]
    model = build_model(hypes)
    assert sum(p.numel() for p in model.parameters()) > 0
    args = hypes["model"]["args"]
    if "shrink_header" in args:
        assert args["shrink_header"]["dim"][-1] == 128  # raw = 32 x 128 = 4096 bpp
        assert anchors["feature_stride"] == 2 and (128 // 2) % 4 == 0
    if path.stem == "point_pillar_no_collaboration":
        # CoBEVT's network (same parameters) on a dataset that loads the ego only
        assert hypes["train_params"]["max_cav"] == 1 and args["max_cav"] == 3
        assert hypes["model"]["core_method"] == "point_pillar_cobevt"
        raw = build_model(load_hypes(SYNTHETIC / "point_pillar_cobevt.yaml"))
        assert {k: v.shape for k, v in raw.state_dict().items()} == {k: v.shape for k, v in model.state_dict().items()}
    if "revqom" in path.stem:
        assert uses_revqom(hypes)
        settings = revqom_settings(hypes)
        k = int(path.stem.rsplit("_k", 1)[1])
        assert settings.codebook_size == k
        assert settings.num_stages == 3 and settings.channel_reduction_ratio == 8  # C_r = 16
        assert settings.ema_alpha == pytest.approx(0.8)
        bits = settings.num_stages * math.log2(k)
        assert {4: 6, 16: 12, 64: 18, 256: 24, 1024: 30}[k] == bits
        codec = model.naive_compressor.codec
        assert codec.channels == 128
    else:
        assert not uses_revqom(hypes)


def _parameter_shapes_outside_fusion(stem: str) -> dict[str, tuple[int, ...]]:
    model = build_model(load_hypes(SYNTHETIC / f"{stem}.yaml"))
    return {k: tuple(v.shape) for k, v in model.state_dict().items() if not k.startswith("fusion_net.")}


@pytest.mark.parametrize("v2xvit, cobevt", [("point_pillar_transformer", "point_pillar_cobevt"),
                                            ("point_pillar_transformer_revqom_k64", "point_pillar_cobevt_revqom_k64")])
def test_v2xvit_files_differ_from_cobevt_only_in_the_fusion(v2xvit: str, cobevt: str) -> None:
    """V2X-ViT's rows compare with CoBEVT's: same data, grid, backbone, codec, heads, loss and optimizer."""
    apply_compat_shims()
    assert _parameter_shapes_outside_fusion(v2xvit) == _parameter_shapes_outside_fusion(cobevt)
    a, b = load_yaml_file(SYNTHETIC / f"{v2xvit}.yaml"), load_yaml_file(SYNTHETIC / f"{cobevt}.yaml")
    for key in ("train_params", "fusion", "preprocess", "data_augment", "postprocess", "loss", "optimizer",
                "lr_scheduler"):
        assert a[key] == b[key], key
    assert a["model"]["core_method"] == "point_pillar_transformer"
    assert b["model"]["core_method"] == "point_pillar_cobevt"
    a_args = {k: v for k, v in a["model"]["args"].items() if k != "transformer"}
    b_args = {k: v for k, v in b["model"]["args"].items() if k != "fax_fusion"}
    assert a_args == b_args
    encoder = a["model"]["args"]["transformer"]["encoder"]
    assert encoder["cav_att_config"]["dim"] == encoder["pwindow_att_config"]["dim"] == 128
    assert encoder["sttf"]["downsample_rate"] == a["postprocess"]["anchor_args"]["feature_stride"]
