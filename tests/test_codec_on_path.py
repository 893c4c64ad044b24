"""The codec is on the path of every model it accepts: the task loss reaches every codec
parameter, and zeroing the codec's output changes the detection head's output.

Runs on the installed OpenCOOD's classes where it has them (opencoodx: attentive fusion,
F-Cooper, V2VNet) and on ours otherwise (CoBEVT, V2X-ViT, Where2comm single and multi
scale); tests/test_opencood_main.py does the same with OpenCOOD main's classes.
"""

from __future__ import annotations

import copy
from pathlib import Path

import pytest

pytest.importorskip("opencood")

from revqom_plugin.opencood.builder import VERIFIED_MODELS, build_model  # noqa: E402
from revqom_plugin.opencood.config import ReVQomConfigError  # noqa: E402

from support.codec_path import assert_codec_on_path  # noqa: E402
from support.opv2v import tiny_cobevt_hypes, tiny_hypes, tiny_v2xvit_hypes, tiny_where2comm_hypes  # noqa: E402

REVQOM = {"codebook_size": 16, "num_stages": 2}


def with_revqom(hypes: dict) -> dict:
    hypes = copy.deepcopy(hypes)
    args = hypes["model"]["args"]
    place = args["base_bev_backbone"] if "compression" in args.get("base_bev_backbone", {}) else args
    place["compression"] = "revqom"
    args["revqom"] = dict(REVQOM)
    return hypes


CASES = {
    "point_pillar_intermediate": lambda root: with_revqom(tiny_hypes("point_pillar_intermediate", root)),
    "point_pillar_fcooper": lambda root: with_revqom(tiny_hypes("point_pillar_fcooper", root)),
    "point_pillar_v2vnet": lambda root: with_revqom(tiny_hypes("point_pillar_v2vnet", root)),
    "point_pillar_cobevt": lambda root: tiny_cobevt_hypes(root, revqom=True),
    "point_pillar_transformer": lambda root: tiny_v2xvit_hypes(root, **REVQOM),
    "where2comm single scale": lambda root: tiny_where2comm_hypes(root, multi_scale=False, revqom=True),
    "where2comm multi scale": lambda root: tiny_where2comm_hypes(root, multi_scale=True, revqom=True),
}


def test_every_verified_model_is_tested_here() -> None:
    tested = {name.split()[0] if " " not in name else "point_pillar_where2comm" for name in CASES}
    assert tested == set(VERIFIED_MODELS)


@pytest.mark.parametrize("case", sorted(CASES))
def test_task_gradient_reaches_every_codec_parameter_and_the_head_depends_on_the_codec(
        case: str, opv2v_root: Path) -> None:
    assert_codec_on_path(CASES[case](opv2v_root))


def test_an_unverified_model_is_refused_with_the_reason(opv2v_root: Path) -> None:
    hypes = with_revqom(tiny_hypes("point_pillar_fcooper", opv2v_root))
    hypes["model"]["core_method"] = "point_pillar_fcooper_variant"
    with pytest.raises(ReVQomConfigError, match="not verified.*bypasses"):
        build_model(hypes)
