"""Every opencoodx PointPillar model with `compression: revqom`: placement, forward, loss, backward."""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import pytest
import torch

pytest.importorskip("opencood")

from revqom_plugin.opencood.builder import build_model, resolved_hypes, stock_hypes  # noqa: E402
from revqom_plugin.opencood.checkpoint import (  # noqa: E402
    CheckpointError,
    init_from_baseline,
    is_codec_key,
    load_strict,
)
from revqom_plugin.opencood.stack import create_opencood_loss  # noqa: E402
from revqom_plugin.opencood.config import ReVQomConfigError, revqom_settings  # noqa: E402
from revqom_plugin.formats.yaml_files import to_plain  # noqa: E402
from revqom_plugin.opencood.hypes import load_hypes  # noqa: E402
from revqom_plugin.opencood.loss import ReVQomLoss  # noqa: E402
from revqom_plugin.opencood.slots import RawProbeSlot, codec_slots, measuring_slots  # noqa: E402

from support.opv2v import tiny_hypes  # noqa: E402
from support.batches import first_batch  # noqa: E402

MODELS = ["point_pillar_intermediate", "point_pillar_fcooper", "point_pillar_v2vnet"]
REPO = Path(__file__).resolve().parents[1]


def with_revqom(hypes: dict, **block) -> dict:
    hypes = copy.deepcopy(hypes)
    hypes["model"]["args"]["compression"] = "revqom"
    hypes["model"]["args"]["revqom"] = {"codebook_size": 16, "num_stages": 2, **block}
    return hypes


@pytest.mark.parametrize("core_method", MODELS)
def test_codec_in_place_forward_loss_backward(opv2v_root: Path, core_method: str) -> None:
    hypes = with_revqom(tiny_hypes(core_method, opv2v_root))
    original = copy.deepcopy(hypes)
    model = build_model(hypes)
    assert to_plain(hypes) == to_plain(original), "build_model must not modify the hypes"
    slots = codec_slots(model)
    expected_slots = 3 if core_method == "point_pillar_intermediate" else 1
    assert len(slots) == expected_slots
    criterion = ReVQomLoss(create_opencood_loss(hypes))
    batch = first_batch(hypes)
    model.train()
    output = model(batch["ego"])
    assert {"psm", "rm", "revqom_losses"} <= set(output)
    assert set(output["revqom_losses"]) == {"commit", "ortho", "recon"}
    agents = int(batch["ego"]["record_len"].sum())
    assert agents == 2, "ego and the collaborator must both reach the codec"
    for slot in slots:
        record = slot.last
        assert record.num_agents == agents
        assert record.indices.shape == (agents, 2, record.height, record.width)
        assert record.bits_per_pixel == 2 * 4
    loss = criterion(output, batch["ego"]["label_dict"])
    task = criterion.loss_dict["task_loss"]
    assert float(loss.detach()) == pytest.approx(
        float(task) + sum(float(criterion.loss_dict[name]) for name in ("commit", "ortho", "recon")), rel=1e-5)
    loss.backward()
    for slot in slots:
        grad = slot.codec.encoder[0].weight.grad
        assert grad is not None and float(grad.abs().sum()) > 0
    # Eval: the features go through real messages.
    model.eval()
    with torch.no_grad():
        model(batch["ego"])
    for slot in slots:
        record = slot.last
        payload = (2 * record.height * record.width * 4 + 7) // 8
        assert record.num_agents == agents and record.sent_bytes == {1: 38 + payload}  # one frame: row 0 the ego


def test_attentive_fusion_codecs_match_each_scale(opv2v_root: Path) -> None:
    model = build_model(with_revqom(tiny_hypes("point_pillar_intermediate", opv2v_root), channel_reduction_ratio=8))
    slots = codec_slots(model)
    assert [s.codec.channels for s in slots] == [64, 128, 256]
    assert [s.codec.reduced_channels for s in slots] == [8, 16, 32]
    batch = first_batch(tiny_hypes("point_pillar_intermediate", opv2v_root))
    model.eval()
    with torch.no_grad():
        model(batch["ego"])
    sizes = [(s.last.height, s.last.width) for s in slots]
    assert sizes[0][0] == 2 * sizes[1][0] == 4 * sizes[2][0]


def test_stock_model_keys_are_kept(opv2v_root: Path) -> None:
    hypes = with_revqom(tiny_hypes("point_pillar_fcooper", opv2v_root))
    baseline = build_model(stock_hypes(hypes))
    model = build_model(hypes)
    base_keys = set(baseline.state_dict())
    new_keys = set(model.state_dict()) - base_keys
    assert base_keys <= set(model.state_dict())
    assert new_keys and all(is_codec_key(k) for k in new_keys)


def test_backbone_fix_freezes_the_codec(opv2v_root: Path) -> None:
    hypes = with_revqom(tiny_hypes("point_pillar_fcooper", opv2v_root))
    hypes["model"]["args"]["backbone_fix"] = True
    model = build_model(hypes)
    (slot,) = codec_slots(model)
    assert not any(p.requires_grad for p in slot.codec.parameters())
    model.train()
    assert not slot.codec.training
    before = slot.codec.quantizer.codebooks.clone()
    model(first_batch(hypes)["ego"])
    assert torch.equal(before, slot.codec.quantizer.codebooks)


def test_resolved_config_keeps_revqom(opv2v_root: Path) -> None:
    hypes = with_revqom(tiny_hypes("point_pillar_v2vnet", opv2v_root))
    resolved = resolved_hypes(hypes, revqom_settings(hypes))
    block = resolved["model"]["args"]["revqom"]
    assert resolved["model"]["args"]["compression"] == "revqom"
    assert block["codebook_size"] == 16 and block["ema_alpha"] == 0.8 and block["channel_reduction_ratio"] == 16
    assert stock_hypes(hypes)["model"]["args"]["compression"] == 0


def test_quantizer_dropout_reaches_the_quantizer(opv2v_root: Path) -> None:
    hypes = with_revqom(tiny_hypes("point_pillar_v2vnet", opv2v_root))
    hypes["model"]["args"]["revqom"]["quantizer_dropout"] = 0.5
    (slot,) = codec_slots(build_model(hypes))
    assert slot.codec.quantizer.quantizer_dropout == 0.5
    assert resolved_hypes(hypes, revqom_settings(hypes))["model"]["args"]["revqom"]["quantizer_dropout"] == 0.5


def test_recon_weight_and_lstsq_init_reach_the_codec(opv2v_root: Path) -> None:
    hypes = with_revqom(tiny_hypes("point_pillar_v2vnet", opv2v_root))
    hypes["model"]["args"]["revqom"].update(recon_weight=0.5, kmeans_init=False)
    (slot,) = codec_slots(build_model(hypes))
    assert slot.codec.recon_weight == 0.5 and not slot.codec.lstsq_init  # follows kmeans_init
    block = resolved_hypes(hypes, revqom_settings(hypes))["model"]["args"]["revqom"]
    assert block["recon_weight"] == 0.5 and block["lstsq_init"] is None


def test_decoder_kernel_size_and_normalization_reach_the_codec(opv2v_root: Path) -> None:
    hypes = with_revqom(tiny_hypes("point_pillar_v2vnet", opv2v_root))
    hypes["model"]["args"]["revqom"].update(decoder_kernel_size=3, normalization="batch")
    (slot,) = codec_slots(build_model(hypes))
    assert slot.codec.decoder[0].kernel_size == (3, 3) and isinstance(slot.codec.encoder[1], torch.nn.BatchNorm2d)
    block = resolved_hypes(hypes, revqom_settings(hypes))["model"]["args"]["revqom"]
    assert block["decoder_kernel_size"] == 3 and block["normalization"] == "batch"


def two_sample_batch(hypes: dict) -> dict:
    """Both training frames collated into one batch: record_len [2, 2], egos at rows 0 and 2."""
    from opencood.data_utils.datasets import build_dataset

    np.random.seed(0)
    dataset = build_dataset(hypes, visualize=False, train=True)
    return dataset.collate_batch_train([dataset[0], dataset[1]])


class FeaturesAtSlot:
    """Forward hook on a codec slot keeping its input and output features."""

    def __call__(self, module: torch.nn.Module, inputs: tuple, output: torch.Tensor) -> None:
        self.inputs, self.output = inputs[0], output


def test_keep_ego_features_passes_each_ego_through(opv2v_root: Path) -> None:
    hypes = with_revqom(tiny_hypes("point_pillar_fcooper", opv2v_root), keep_ego_features=True)
    model = build_model(hypes)
    (slot,) = codec_slots(model)
    assert slot.keep_ego_features and resolved_hypes(hypes, revqom_settings(hypes))["model"]["args"]["revqom"]["keep_ego_features"]
    seen = FeaturesAtSlot()
    slot.register_forward_hook(seen)
    batch = two_sample_batch(hypes)["ego"]
    assert batch["record_len"].tolist() == [2, 2]
    model.train()
    output = model(batch)
    assert slot.ego_rows.tolist() == [0, 2]
    for row in (0, 2):
        assert torch.equal(seen.output[row], seen.inputs[row])  # the ego's own features, untouched
    for row in (1, 3):  # collaborators: the reconstruction, not the input
        assert not torch.allclose(seen.output[row], seen.inputs[row], atol=1e-3)
    assert slot.last.indices.shape[0] == 4 and set(output["revqom_losses"]) == {"commit", "ortho", "recon"}
    output["psm"].sum().backward()
    assert float(slot.codec.encoder[0].weight.grad.abs().sum()) > 0  # collaborators still train the codec

    model.eval()
    with torch.no_grad():
        model(batch)
    reconstructed = slot.wire.decompress(slot.wire.compress(seen.inputs))
    for row in range(4):
        expected = seen.inputs[row] if row in (0, 2) else reconstructed[row]
        torch.testing.assert_close(seen.output[row], expected, atol=1e-4, rtol=1e-3)
    size = 38 + (2 * slot.last.height * slot.last.width * 4 + 7) // 8
    assert slot.last.sent_bytes == {1: size, 3: size}  # the egos (rows 0, 2) never send

    slot.ego_rows = torch.tensor([0, 4])
    with pytest.raises(ValueError, match="ego rows"):
        slot(seen.inputs)
    slot.ego_rows = None
    with pytest.raises(RuntimeError, match="record_len"):
        slot(seen.inputs)


@pytest.mark.parametrize(
    "block, key",
    [({"codebok_size": 64}, "codebok_size"), ({"codebook_size": 48}, "codebook_size"),
     ({"channel_reduction_ratio": 24}, "channel_reduction_ratio"), ({"ema_alpha": 1.5}, "ema_alpha"),
     ({"num_stages": "3"}, "num_stages"), ({"kmeans_init": 1}, "kmeans_init"),
     ({"quantizer_dropout": 1.5}, "quantizer_dropout"), ({"recon_weight": -1.0}, "recon_weight"),
     ({"kmeans_init": False, "lstsq_init": True}, "lstsq_init"), ({"keep_ego_features": "yes"}, "keep_ego_features"),
     ({"decoder_kernel_size": 2}, "decoder_kernel_size"), ({"normalization": "layer"}, "normalization"),
     ({"normalization": 1}, "normalization")],
)
def test_bad_revqom_blocks_name_the_key(opv2v_root: Path, block: dict, key: str) -> None:
    hypes = tiny_hypes("point_pillar_fcooper", opv2v_root)
    hypes["model"]["args"]["compression"] = "revqom"
    hypes["model"]["args"]["revqom"] = block
    with pytest.raises(ReVQomConfigError, match=key):
        build_model(hypes)


def test_other_compression_strings_and_orphan_blocks_are_refused(opv2v_root: Path) -> None:
    hypes = tiny_hypes("point_pillar_fcooper", opv2v_root)
    hypes["model"]["args"]["compression"] = "rvq"
    with pytest.raises(ReVQomConfigError, match="rvq"):
        build_model(hypes)
    hypes["model"]["args"]["compression"] = 0
    hypes["model"]["args"]["revqom"] = {}
    with pytest.raises(ReVQomConfigError, match="not 'revqom'"):
        build_model(hypes)


def test_raw_probe_measures_uncompressed_models(opv2v_root: Path) -> None:
    hypes = tiny_hypes("point_pillar_fcooper", opv2v_root)
    model = build_model(hypes, probe_raw=True)
    assert not codec_slots(model) and isinstance(measuring_slots(model)[0], RawProbeSlot)
    assert not list(measuring_slots(model)[0].parameters())
    model.eval()
    with torch.no_grad():
        model(first_batch(hypes)["ego"])
    record = measuring_slots(model)[0].last
    assert record.channels == 256 and record.bits_per_pixel == 32 * 256
    assert set(model.state_dict()) == set(build_model(hypes).state_dict())


def test_checkpoint_loading_rules(opv2v_root: Path, tmp_path: Path) -> None:
    hypes = with_revqom(tiny_hypes("point_pillar_fcooper", opv2v_root))
    baseline = build_model(stock_hypes(hypes))
    torch.save(baseline.state_dict(), tmp_path / "net_epoch3.pth")
    model = build_model(hypes)
    report = init_from_baseline(model, str(tmp_path))
    assert report.new and all(is_codec_key(k) for k in report.new)
    assert not report.unexpected and len(report.loaded) == len(baseline.state_dict())
    assert torch.equal(model.cls_head.weight, baseline.cls_head.weight)
    assert "codec tensors" in report.summary()
    with pytest.raises(CheckpointError, match="codec keys differ"):
        load_strict(model, str(tmp_path))  # a baseline checkpoint is not a ReVQom checkpoint
    torch.save(model.state_dict(), tmp_path / "revqom.pth")
    with pytest.raises(CheckpointError, match="unexpected keys"):
        load_strict(build_model(stock_hypes(hypes)), str(tmp_path / "revqom.pth"))
    other = build_model(with_revqom(tiny_hypes("point_pillar_fcooper", opv2v_root), codebook_size=64))
    with pytest.raises(CheckpointError, match="wrong shape"):
        load_strict(other, str(tmp_path / "revqom.pth"))
    fresh = build_model(hypes)
    load_strict(fresh, str(tmp_path / "revqom.pth"))
    assert torch.equal(codec_slots(fresh)[0].codec.quantizer.codebooks, codec_slots(model)[0].codec.quantizer.codebooks)
    (tmp_path / "junk.pth").write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="cannot read"):
        load_strict(fresh, str(tmp_path / "junk.pth"))
    with pytest.raises(CheckpointError, match="does not exist"):
        load_strict(fresh, str(tmp_path / "missing.pth"))


@pytest.mark.parametrize("name", ["point_pillar_fcooper_revqom", "point_pillar_v2vnet_revqom",
                                  "point_pillar_intermediate_revqom"])
def test_shipped_hypes_build(name: str) -> None:
    hypes = load_hypes(REPO / "hypes_yaml" / f"{name}.yaml")
    model = build_model(hypes)
    assert codec_slots(model) and all(s.codec.bits_per_pixel == 18 for s in codec_slots(model))
