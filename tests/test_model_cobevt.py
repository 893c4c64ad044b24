"""CoBEVT (`point_pillar_cobevt`): SwapFusionEncoder masks and shapes, the model, the resolver,
ReVQom in the naive_compressor slot, and the shipped hypes."""

from __future__ import annotations

import copy
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

pytest.importorskip("opencood")

from revqom_plugin.opencood.shims import apply_compat_shims
from revqom_plugin.opencood.stack import create_opencood_loss  # noqa: E402

apply_compat_shims()

from revqom_plugin.opencood.builder import build_model  # noqa: E402
from revqom_plugin.opencood.config import ReVQomConfigError  # noqa: E402
from revqom_plugin.opencood.hypes import load_hypes  # noqa: E402
from revqom_plugin.opencood.loss import ReVQomLoss  # noqa: E402
from revqom_plugin.opencood.models import resolve_model  # noqa: E402
from revqom_plugin.opencood.models import point_pillar_cobevt as cobevt_module  # noqa: E402
from revqom_plugin.fusion.swap_fusion_modules import (  # noqa: E402
    SwapFusionEncoder,
    _from_groups,
    _to_groups,
)
from revqom_plugin.opencood.models.point_pillar_cobevt import PointPillarCoBEVT  # noqa: E402
from revqom_plugin.opencood.slots import CodecSlot, codec_slots  # noqa: E402

from support.opv2v import tiny_cobevt_hypes  # noqa: E402
from support.batches import first_batch, synthetic_pillars  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
AGENTS = 4


def fax(**over) -> dict:
    cfg = {"input_dim": 32, "mlp_dim": 48, "agent_size": AGENTS, "window_size": 4, "dim_head": 8,
           "drop_out": 0.1, "depth": 2, "mask": True}
    return {**cfg, **over}


def agent_mask(counts: list[int], length: int = AGENTS) -> torch.Tensor:
    mask = torch.zeros(len(counts), length, dtype=torch.long)
    for i, n in enumerate(counts):
        mask[i, :n] = 1
    return mask


# ---------------------------------------------------------------- SwapFusionEncoder


@pytest.mark.parametrize("n", range(1, AGENTS + 1))
def test_encoder_forward_backward_for_every_agent_count(n: int) -> None:
    encoder = SwapFusionEncoder(fax()).train()
    x = torch.randn(2, AGENTS, 32, 8, 12, requires_grad=True)
    out = encoder(x, agent_mask([n, AGENTS]))
    assert out.shape == (2, 32, 8, 12)
    out.square().mean().backward()
    assert all(p.grad is not None and torch.isfinite(p.grad).all() for p in encoder.parameters())
    assert float(x.grad[0, :n].abs().sum()) > 0
    assert torch.count_nonzero(x.grad[0, n:]) == 0, "padding agents must get no gradient"


@pytest.mark.parametrize("n", [1, 2, 3])
def test_padding_agents_do_not_change_the_result(n: int) -> None:
    encoder = SwapFusionEncoder(fax()).eval()
    x = torch.randn(1, AGENTS, 32, 8, 16)
    mask = agent_mask([n])
    with torch.no_grad():
        reference = encoder(x, mask)
        noisy = x.clone()
        noisy[:, n:] = 10 * torch.randn_like(noisy[:, n:])
        assert torch.allclose(encoder(noisy, mask), reference, atol=1e-6)
        # main's per-pixel mask form [B, H, W, 1, L] gives the same result
        per_pixel = mask[:, None, None, None, :].expand(1, 8, 16, 1, AGENTS)
        assert torch.allclose(encoder(x, per_pixel), reference, atol=1e-6)
        # fewer agent slots than agent_size: same result
        assert torch.allclose(encoder(x[:, :n], mask[:, :n]), reference, atol=1e-5)
        if n > 1:  # a real collaborator does change the ego's result
            other = x.clone()
            other[:, n - 1] = torch.randn_like(other[:, n - 1])
            assert not torch.allclose(encoder(other, mask), reference, atol=1e-3)


def test_unmasked_mean_is_main_reduction_when_all_agents_are_real() -> None:
    masked = SwapFusionEncoder(fax(drop_out=0.0)).eval()
    plain = SwapFusionEncoder(fax(drop_out=0.0, agent_reduce="mean"))
    plain.load_state_dict(masked.state_dict())
    x = torch.randn(2, AGENTS, 32, 4, 8)
    with torch.no_grad():
        assert torch.allclose(masked(x, agent_mask([AGENTS, AGENTS])), plain.eval()(x), atol=1e-6)
        assert not torch.allclose(masked(x, agent_mask([2, 3])), plain(x, agent_mask([2, 3])), atol=1e-4)


def test_window_and_grid_groups() -> None:
    h, w, ws = 8, 12, 4
    rows, cols = torch.meshgrid(torch.arange(h), torch.arange(w), indexing="ij")
    coords = torch.stack([rows, cols], -1).reshape(1, 1, h, w, 2).expand(2, 3, h, w, 2)
    window = _to_groups(coords, ws, grid=False)  # [2 * 2 * 3, 3, 4, 4, 2]
    grid = _to_groups(coords, ws, grid=True)
    assert window.shape == grid.shape == (2 * (h // ws) * (w // ws), 3, ws, ws, 2)
    # window group (x=1, y=2): rows 4..7, columns 8..11
    assert window[1 * 3 + 2, 0, :, :, 0].unique().tolist() == [4, 5, 6, 7]
    assert window[1 * 3 + 2, 0, :, :, 1].unique().tolist() == [8, 9, 10, 11]
    # grid group (x=1, y=2): rows 1, 3, 5, 7 and columns 2, 5, 8, 11 (spread over the map)
    assert grid[1 * 3 + 2, 0, :, 0, 0].tolist() == [1, 3, 5, 7]
    assert grid[1 * 3 + 2, 0, 0, :, 1].tolist() == [2, 5, 8, 11]
    for groups, is_grid in ((window, False), (grid, True)):
        assert torch.equal(_from_groups(groups, 2, h, w, is_grid), coords)


def test_encoder_refuses_bad_shapes_and_configs() -> None:
    encoder = SwapFusionEncoder(fax())
    with pytest.raises(ValueError, match="not divisible by fax_fusion.window_size 4"):
        encoder(torch.randn(1, 2, 32, 8, 10), agent_mask([2], 2))
    with pytest.raises(ValueError, match="agent_size"):
        encoder(torch.randn(1, AGENTS + 1, 32, 8, 8))
    with pytest.raises(ValueError, match="mask must be"):
        encoder(torch.randn(1, 2, 32, 8, 8), torch.ones(2, 2))
    with pytest.raises(ValueError, match=r"\[B, L, 32, H, W\]"):
        encoder(torch.randn(1, 2, 16, 8, 8))
    with pytest.raises(ValueError, match="dim_head"):
        SwapFusionEncoder(fax(dim_head=12))
    with pytest.raises(ValueError, match="window_size"):
        SwapFusionEncoder({k: v for k, v in fax().items() if k != "window_size"})
    with pytest.raises(ValueError, match="agent_reduce"):
        SwapFusionEncoder(fax(agent_reduce="max"))


@pytest.mark.parametrize("mask", [True, False])
def test_parameter_names_are_main_s(mask: bool) -> None:
    """Same state-dict keys and shapes as OpenCOOD main's SwapFusionEncoder: its
    SwapFusionBlockMask (mask: true) or SwapFusionBlock, units in ``block`` (mask: false)."""
    state = SwapFusionEncoder(fax(depth=1, mask=mask)).state_dict()
    heads, table = 32 // 8, (2 * AGENTS - 1) * (2 * 4 - 1) ** 2
    expected = {"mlp_head.2.weight": (32,), "mlp_head.2.bias": (32,), "mlp_head.3.weight": (32, 32),
                "mlp_head.3.bias": (32,)}
    for name, index in (("window", 1), ("grid", 5)):
        att, ffd = f"layers.0.{name}_attention", f"layers.0.{name}_ffd"
        if not mask:
            att, ffd = f"layers.0.block.{index}", f"layers.0.block.{index + 1}"
        expected.update({
            f"{att}.norm.weight": (32,), f"{att}.norm.bias": (32,), f"{att}.fn.to_qkv.weight": (96, 32),
            f"{att}.fn.to_out.0.weight": (32, 32), f"{att}.fn.relative_position_bias_table.weight": (table, heads),
            f"{att}.fn.relative_position_index": (AGENTS * 16, AGENTS * 16),
            f"{ffd}.norm.weight": (32,), f"{ffd}.norm.bias": (32,), f"{ffd}.fn.net.0.weight": (48, 32),
            f"{ffd}.fn.net.0.bias": (48,), f"{ffd}.fn.net.3.weight": (32, 48), f"{ffd}.fn.net.3.bias": (32,),
        })
    assert {k: tuple(v.shape) for k, v in state.items()} == expected


def test_mask_false_is_the_same_block_under_main_s_other_names() -> None:
    """mask: false only renames (block.1/2/5/6) and stops masking; with every agent real and
    the same weights, both layouts give the same result."""
    masked = SwapFusionEncoder(fax(drop_out=0.0, agent_reduce="mean")).eval()
    plain = SwapFusionEncoder(fax(drop_out=0.0, agent_reduce="mean", mask=False)).eval()
    renamed = {}
    for key, value in masked.state_dict().items():
        for unit, index in (("window_attention", 1), ("window_ffd", 2), ("grid_attention", 5), ("grid_ffd", 6)):
            key = key.replace(f".{unit}.", f".block.{index}.")
        renamed[key] = value
    plain.load_state_dict(renamed, strict=True)
    assert plain.layers[0].grid_ffd is plain.layers[0].block[6]
    x = torch.randn(2, AGENTS, 32, 8, 8)
    with torch.no_grad():
        reference = masked(x, agent_mask([AGENTS, AGENTS]))
        torch.testing.assert_close(plain(x, agent_mask([AGENTS, AGENTS])), reference)
        # without the mask, padding agents are keys (main's behaviour for mask: false): with
        # the reduction over real agents only, their values still change the result
        plain.agent_reduce = masked.agent_reduce = "masked_mean"
        noisy = x.clone()
        noisy[1, 2:] = 10 * torch.randn_like(noisy[1, 2:])
        short = agent_mask([AGENTS, 2])
        assert torch.allclose(masked(noisy, short)[1], masked(x, short)[1], atol=1e-6)
        assert not torch.allclose(plain(noisy, short)[1], plain(x, short)[1], atol=1e-3)


# ---------------------------------------------------------------- PointPillarCoBEVT on synthetic voxels


def small_args(**over) -> dict:
    """32 x 32 pillars -> 8 x 8 fused map, 32 channels."""
    args = {
        "voxel_size": [0.8, 0.8, 4.0], "lidar_range": [-12.8, -12.8, -3.0, 12.8, 12.8, 1.0],
        "anchor_number": 2, "max_cav": AGENTS, "compression": 0, "backbone_fix": False,
        "pillar_vfe": {"use_norm": True, "with_distance": False, "use_absolute_xyz": True, "num_filters": [64]},
        "point_pillar_scatter": {"num_features": 64, "grid_size": np.array([32, 32, 1])},
        "base_bev_backbone": {"layer_nums": [1, 1, 1], "layer_strides": [2, 2, 2], "num_filters": [16, 32, 64],
                              "upsample_strides": [1, 2, 4], "num_upsample_filter": [32, 32, 32]},
        "shrink_header": {"kernal_size": [3], "stride": [2], "padding": [1], "dim": [32], "input_dim": 96},
        "fax_fusion": fax(depth=1),
    }
    args.update(over)
    return args


def synthetic_batch(record_len: list[int]) -> dict:
    """Random pillars on the 32 x 32 grid of :func:`small_args`."""
    return synthetic_pillars(record_len, grid=32, pillars=60, points=8, voxel=0.8, seed=sum(record_len))


@pytest.mark.parametrize("record_len", [[1], [2, AGENTS], [3, 1]])
def test_model_forward_backward_shapes(record_len: list[int]) -> None:
    model = PointPillarCoBEVT(small_args()).train()
    out = model(synthetic_batch(record_len))
    assert set(out) == {"psm", "rm"}
    assert out["psm"].shape == (len(record_len), 2, 8, 8) and out["rm"].shape == (len(record_len), 14, 8, 8)
    (out["psm"].mean() + out["rm"].mean()).backward()
    assert float(model.pillar_vfe.pfn_layers[0].linear.weight.grad.abs().sum()) > 0


def test_model_compression_slot_backbone_fix_and_errors() -> None:
    plain = PointPillarCoBEVT(small_args())
    assert plain.compression is False and not hasattr(plain, "naive_compressor")
    model = PointPillarCoBEVT(small_args(compression=4, backbone_fix=True))
    assert model.compression is True
    assert model.naive_compressor.encoder[0].out_channels == 8
    trainable = {name.split(".")[0] for name, p in model.named_parameters() if p.requires_grad}
    assert trainable == {"fusion_net"}
    with pytest.raises(ValueError, match="build_model"):
        PointPillarCoBEVT(small_args(compression="revqom"))
    with pytest.raises(ValueError, match="input_dim"):
        PointPillarCoBEVT(small_args(fax_fusion=fax(input_dim=64)))
    with pytest.raises(ValueError, match="agent_size"):
        PointPillarCoBEVT(small_args(fax_fusion=fax(agent_size=AGENTS - 1)))


# ---------------------------------------------------------------- through OpenCOOD, on the tiny fixture


def test_resolver_provides_the_model_and_it_trains(opv2v_root: Path) -> None:
    hypes = tiny_cobevt_hypes(opv2v_root)
    model = build_model(hypes)
    assert type(model).__name__ == "PointPillarCoBEVT"
    if resolve_model("point_pillar_cobevt") == "revqom_plugin":  # opencoodx: ours
        assert sys.modules["opencood.models.point_pillar_cobevt"] is cobevt_module
        assert isinstance(model, PointPillarCoBEVT)
    batch = first_batch(hypes)["ego"]
    assert batch["record_len"].tolist() == [2]
    model.train()
    out = model(batch)
    assert out["psm"].shape == (1, 2, 32, 32) and out["rm"].shape == (1, 14, 32, 32)
    criterion = create_opencood_loss(hypes)
    loss = criterion(out, batch["label_dict"])
    loss.backward()
    assert torch.isfinite(loss)
    assert float(model.fusion_net.layers[0].window_attention.fn.to_qkv.weight.grad.abs().sum()) > 0


def test_revqom_in_the_naive_compressor_slot(opv2v_root: Path) -> None:
    hypes = tiny_cobevt_hypes(opv2v_root, revqom=True)
    model = build_model(hypes)
    (slot,) = codec_slots(model)
    assert model.naive_compressor is slot and model.compression is True
    assert slot.codec.channels == 256
    batch = first_batch(hypes)["ego"]
    model.train()
    out = model(batch)
    assert {"psm", "rm", "revqom_losses"} <= set(out)
    assert slot.last.num_agents == 2, "the ego and the collaborator both go through the codec"
    assert (slot.last.channels, slot.last.height, slot.last.width) == (256, 32, 32)
    criterion = ReVQomLoss(create_opencood_loss(hypes))
    loss = criterion(out, batch["label_dict"])
    loss.backward()
    assert float(slot.codec.encoder[0].weight.grad.abs().sum()) > 0
    assert float(model.fusion_net.mlp_head[3].weight.grad.abs().sum()) > 0
    model.eval()
    with torch.no_grad():
        out = model(batch)
    assert out["psm"].shape == (1, 2, 32, 32) and slot.last.sent_bytes is not None


def test_revqom_backbone_fix_trains_only_the_fusion(opv2v_root: Path) -> None:
    hypes = tiny_cobevt_hypes(opv2v_root, revqom=True)
    hypes["model"]["args"]["backbone_fix"] = True
    model = build_model(hypes)
    trainable = {name.split(".")[0] for name, p in model.named_parameters() if p.requires_grad}
    assert trainable == {"fusion_net"}
    assert codec_slots(model)[0].frozen


def test_revqom_freeze_network_trains_only_the_codec(opv2v_root: Path) -> None:
    hypes = tiny_cobevt_hypes(opv2v_root, revqom=True)
    hypes["model"]["args"]["revqom"]["freeze_network"] = True
    model = build_model(hypes)
    trainable = {name.split(".")[0] for name, p in model.named_parameters() if p.requires_grad}
    assert trainable == {"naive_compressor"}
    before = {k: v.clone() for k, v in model.state_dict().items()}
    batch = first_batch(hypes)["ego"]
    optimizer = torch.optim.Adam([p for p in model.parameters() if p.requires_grad], lr=1e-2)
    model.train()
    out = model(batch)
    ReVQomLoss(create_opencood_loss(hypes))(out, batch["label_dict"]).backward()
    optimizer.step()
    assert model.naive_compressor.training and model.naive_compressor.codec.training
    assert not model.fusion_net.training and not model.backbone.training
    changed = {k for k, v in model.state_dict().items() if not torch.equal(v, before[k])}
    assert changed and all(k.startswith("naive_compressor.") for k in changed), sorted(changed)
    assert any(".running_mean" in k for k in before if k.startswith("backbone.")), "a BatchNorm to keep fixed"


def test_revqom_freeze_network_refuses_backbone_fix(opv2v_root: Path) -> None:
    hypes = tiny_cobevt_hypes(opv2v_root, revqom=True)
    hypes["model"]["args"]["revqom"]["freeze_network"] = True
    hypes["model"]["args"]["backbone_fix"] = True
    with pytest.raises(ReVQomConfigError, match="freeze_network.*backbone_fix"):
        build_model(hypes)


@pytest.mark.parametrize("name", ["point_pillar_cobevt", "point_pillar_cobevt_revqom"])
def test_shipped_hypes_load_and_build(name: str) -> None:
    hypes = load_hypes(REPO / "hypes_yaml" / f"{name}.yaml")
    stock = copy.deepcopy(hypes)
    model = build_model(hypes)
    assert type(model).__name__ == "PointPillarCoBEVT"
    assert hypes["model"]["args"]["fax_fusion"]["agent_size"] == hypes["train_params"]["max_cav"] == 5
    assert hypes["postprocess"]["anchor_args"]["feature_stride"] == 4
    if name.endswith("revqom"):
        (slot,) = codec_slots(model)
        assert isinstance(model.naive_compressor, CodecSlot)
        assert slot.codec.channels == 256 and slot.codec.bits_per_pixel == 18
    else:
        assert not codec_slots(model) and model.compression is False
        assert stock["lr_scheduler"]["core_method"] == "cosineannealwarm"
