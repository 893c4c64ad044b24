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
import torch

pytest.importorskip("opencood")

from revqom_plugin.opencood.builder import VERIFIED_MODELS, build_model  # noqa: E402
from revqom_plugin.opencood.config import ReVQomConfigError  # noqa: E402

from support.batches import first_batch  # noqa: E402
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


def test_opencood_autoencoder_is_counted_at_its_encoder(opv2v_root: Path) -> None:
    """`compression: 4`: each collaborator sends C/4 float32 channels per pixel, against C raw."""
    from revqom_plugin.opencood.inference import method_description
    from revqom_plugin.opencood.meter import CommunicationMeter
    from revqom_plugin.opencood.slots import measuring_slots

    hypes = tiny_cobevt_hypes(opv2v_root)
    hypes["model"]["args"]["compression"] = 4
    model = build_model(hypes, probe_raw=True).eval()
    assert not any(key.startswith("autoencoder_probe") for key in model.state_dict())  # OpenCOOD's own keys
    batch = first_batch(hypes, train=False)["ego"]
    with torch.no_grad():
        model(batch)
    meter = CommunicationMeter()
    meter.add_frame([record for slot in measuring_slots(model) for record in slot.records])
    summary = meter.summary()
    senders = int(batch["record_len"].sum()) - 1
    assert senders > 0
    assert summary["bytes_per_agent_frame"] == 32 * 32 * (256 // 4) * 4  # 32 x 32 map, 64 float32 channels
    assert summary["compression_ratio"] == 4.0
    description = method_description(hypes, None)
    assert description["codec"] == "autoencoder" and description["compression_N"] == 4
