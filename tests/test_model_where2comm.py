"""Where2comm (our ``point_pillar_where2comm`` for OpenCOOD installs that lack it).

Synthetic pillars on a 32 x 32 grid for shapes, agent counts, selection and fusion; the
tiny OPV2V fixture for OpenCOOD's dataset -> model -> PointPillarLoss path, with and
without the ReVQom codec in the naive_compressor slot.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch

pytest.importorskip("opencood")

from revqom_plugin.opencood.shims import apply_compat_shims
from revqom_plugin.opencood.stack import create_opencood_loss  # noqa: E402

apply_compat_shims()

from revqom_plugin.opencood.builder import build_model  # noqa: E402
from revqom_plugin.opencood.hypes import load_hypes  # noqa: E402
from revqom_plugin.opencood.loss import ReVQomLoss  # noqa: E402
from revqom_plugin.opencood.models import resolve_model  # noqa: E402
from revqom_plugin.fusion.where2comm_attn import (  # noqa: E402
    AttentionFusion,
    Communication,
    Where2comm,
    gaussian_kernel,
)
from revqom_plugin.opencood.models.point_pillar_where2comm import PointPillarWhere2comm  # noqa: E402
from revqom_plugin.opencood.slots import codec_slots  # noqa: E402

from support.opv2v import tiny_where2comm_hypes  # noqa: E402
from support.batches import first_batch, synthetic_pillars  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
GRID = 32  # pillars per side of the synthetic inputs
FINAL = GRID // 4  # psm resolution (backbone /2, shrink_conv /2)


def fusion_args(multi_scale: bool, threshold: float = 0.01, fully: bool = False, smooth: bool = True) -> dict:
    communication: dict = {"round": 1, "threshold": threshold}
    if smooth:
        communication["gaussian_smooth"] = {"k_size": 5, "c_sigma": 1.0}
    return {"fully": fully, "voxel_size": [0.4, 0.4, 4], "downsample_rate": 4, "in_channels": 64,
            "multi_scale": multi_scale, "layer_nums": [1, 1, 1], "num_filters": [16, 32, 64],
            "communication": communication}


def small_args(multi_scale: bool = False, max_cav: int = 3, **fusion) -> dict:
    half = GRID * 0.4 / 2
    return {
        "voxel_size": [0.4, 0.4, 4], "lidar_range": [-half, -half, -3, half, half, 1], "anchor_number": 2,
        "head_dim": 64, "max_cav": max_cav, "compression": 0, "backbone_fix": False,
        "pillar_vfe": {"use_norm": True, "with_distance": False, "use_absolute_xyz": True, "num_filters": [64]},
        "point_pillar_scatter": {"num_features": 64, "grid_size": np.array([GRID, GRID, 1])},
        "base_bev_backbone": {"layer_nums": [1, 1, 1], "layer_strides": [2, 2, 2], "num_filters": [16, 32, 64],
                              "upsample_strides": [1, 2, 4], "num_upsample_filter": [32, 32, 32]},
        "shrink_header": {"kernal_size": [3], "stride": [2], "padding": [1], "dim": [64], "input_dim": 96},
        "where2comm_fusion": fusion_args(multi_scale, **fusion),
    }


def synthetic_batch(record_len: list[int], max_cav: int = 3, seed: int = 0) -> dict:
    """OpenCOOD's ``batch['ego']`` keys with random pillars for every agent."""
    return synthetic_pillars(record_len, grid=GRID, pillars=60, points=8, seed=seed, max_cav=max_cav)


def egos(record_len: list[int]) -> list[int]:
    return [int(sum(record_len[:b])) for b in range(len(record_len))]


def reference_fusion(x: torch.Tensor, masks: torch.Tensor, record_len: list[int]) -> torch.Tensor:
    """Main's semantics written out: masked maps, full self-attention over agents per pixel, ego row."""
    out = []
    for part, mask in zip(torch.split(x, record_len), torch.split(masks, record_len)):
        part = part * mask
        L, C, H, W = part.shape
        seq = part.reshape(L, C, H * W).permute(2, 0, 1)  # [HW, L, C]
        attn = torch.softmax(seq @ seq.transpose(1, 2) / math.sqrt(C), dim=-1)
        out.append((attn @ seq).permute(1, 2, 0).reshape(L, C, H, W)[0])
    return torch.stack(out)


# ---------------------------------------------------------------------------------------
# synthetic inputs
# ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("multi_scale", [False, True])
@pytest.mark.parametrize("record_len", [[1], [2], [3], [3, 1, 2]])
def test_forward_backward_any_agent_count(multi_scale: bool, record_len: list[int]) -> None:
    model = PointPillarWhere2comm(small_args(multi_scale))
    model.train()
    out = model(synthetic_batch(record_len))
    b, n = len(record_len), sum(record_len)
    assert out["psm"].shape == (b, 2, FINAL, FINAL)
    assert out["rm"].shape == (b, 14, FINAL, FINAL)
    com = out["com"]
    assert torch.is_tensor(com) and com.dim() == 0 and 0.0 <= float(com) <= 1.0
    masks = out["comm_masks"]
    assert masks.shape == (n, 1, FINAL, FINAL) and not masks.requires_grad
    assert set(masks.unique().tolist()) <= {0.0, 1.0}
    assert bool((masks[egos(record_len)] == 1).all())
    (out["psm"].sum() + out["rm"].sum()).backward()
    for module in (model.pillar_vfe, model.backbone, model.shrink_conv, model.cls_head):
        grads = [p.grad for p in module.parameters() if p.requires_grad]
        assert grads and all(g is not None for g in grads)
        assert sum(float(g.abs().sum()) for g in grads) > 0


@pytest.mark.parametrize("multi_scale", [False, True])
def test_rate_drops_as_threshold_rises(multi_scale: bool) -> None:
    record_len = [3, 2]
    model = PointPillarWhere2comm(small_args(multi_scale)).eval()
    batch = synthetic_batch(record_len, seed=3)
    seen: dict = {}

    def keep_psm(module: torch.nn.Module, args: tuple) -> None:
        seen.setdefault("psm", args[1].detach())

    model.fusion_net.register_forward_pre_hook(keep_psm)
    communication = model.fusion_net.naive_communication
    with torch.no_grad():
        model(batch)
        conf = communication.confidence(seen["psm"])
    levels = torch.quantile(conf.flatten(), torch.tensor([0.0, 0.2, 0.4, 0.6, 0.8, 1.0]))
    thresholds = [float(levels[0]) - 1e-4, *[float(v) for v in levels[1:-1]], float(levels[-1]) + 1e-4]
    rates, sent = [], []
    for threshold in thresholds:
        communication.threshold = threshold
        with torch.no_grad():
            out = model(batch)
        rates.append(float(out["com"]))
        sent.append(float(model.fusion_net.last.transmitted_pixels().sum()))
        # com is main's rate: per sample, selected / (L * H * W) (the ego's own selection
        # counted, before the ego keeps its map), averaged over the samples
        expected = np.mean([float((part > threshold).float().mean()) for part in torch.split(conf, record_len)])
        assert rates[-1] == pytest.approx(expected, abs=1e-6)
        assert bool((out["comm_masks"][egos(record_len)] == 1).all())
    assert all(a >= b for a, b in zip(rates, rates[1:])), rates
    assert all(a >= b for a, b in zip(sent, sent[1:])), sent
    assert rates[0] == 1.0 and rates[-1] == 0.0 and sent[-1] == 0.0


def test_threshold_zero_and_fully_send_everything() -> None:
    batch = synthetic_batch([2, 3])
    model = PointPillarWhere2comm(small_args(threshold=0)).eval()
    with torch.no_grad():
        out = model(batch)
    assert float(out["com"]) == 1.0 and bool((out["comm_masks"] == 1).all())
    model = PointPillarWhere2comm(small_args(fully=True)).train()
    out = model(batch)
    assert float(out["com"]) == 1.0 and bool((out["comm_masks"] == 1).all())


def test_training_selects_random_top_k_and_keeps_the_ego() -> None:
    record_len = [3, 1, 2]
    communication = Communication({"threshold": 0.5}).train()
    psm = torch.randn(sum(record_len), 2, 6, 7)
    conf = communication.confidence(psm).flatten(1)
    counts_seen = set()
    for seed in range(12):
        torch.manual_seed(seed)
        record = communication(psm, record_len)
        selected = record.selected.flatten(1)
        assert bool((record.masks[egos(record_len)] == 1).all())
        for rows, c in zip(torch.split(selected, record_len), torch.split(conf, record_len)):
            k = rows.sum(dim=1)
            assert bool((k == k[0]).all()), "one K per sample"
            counts_seen.add(int(k[0]))
            for row, values in zip(rows, c):
                if 0 < int(row.sum()) < row.numel():
                    assert float(values[row == 1].min()) >= float(values[row == 0].max())
        rates = [float(part.mean()) for part in torch.split(selected, record_len)]
        assert float(record.rate) == pytest.approx(np.mean(rates), abs=1e-6)
    assert len(counts_seen) > 3, "K is random"


def test_fusion_matches_main_semantics_and_ego_is_never_masked() -> None:
    record_len = [3, 1, 2]
    fusion = Where2comm(fusion_args(False, threshold=0.6, smooth=False) | {"in_channels": 8}).eval()
    x = torch.randn(sum(record_len), 8, 5, 6)
    psm = torch.randn(sum(record_len), 2, 5, 6)
    fused, rate = fusion(x, psm, record_len)
    masks = fusion.last.masks
    assert fused.shape == (3, 8, 5, 6)
    assert 0 < float(masks[[1, 2, 5]].mean()) < 1, "collaborators are partly masked"
    assert bool((masks[egos(record_len)] == 1).all())
    torch.testing.assert_close(fused, reference_fusion(x, masks, record_len))
    # a lone ego fuses with nobody: its map comes back unchanged, whatever it selected
    torch.testing.assert_close(fused[1], x[3])
    # nothing selected: collaborators send zeros, the ego still uses all of its own map
    fusion.naive_communication.threshold = 1.0
    fused, rate = fusion(x, psm, record_len)
    assert float(rate) == 0.0 and float(fusion.last.transmitted_pixels().sum()) == 0.0
    torch.testing.assert_close(fused, reference_fusion(x, fusion.last.masks, record_len))
    assert bool((fused[0] != 0).any())


def test_model_fuses_unmasked_ego_features_in_training() -> None:
    record_len = [2, 3]
    model = PointPillarWhere2comm(small_args()).train()
    inputs: list[torch.Tensor] = []
    fused_inputs: list[torch.Tensor] = []

    def recorder(into: list) -> object:
        def hook(module: torch.nn.Module, args: tuple) -> None:
            into.append(args[0].detach())
        return hook

    model.fusion_net.register_forward_pre_hook(recorder(inputs))
    model.fusion_net.fuse_modules.register_forward_pre_hook(recorder(fused_inputs))
    out = model(synthetic_batch(record_len))
    for ego, part in zip(egos(record_len), fused_inputs):
        torch.testing.assert_close(part[0], inputs[0][ego])
    masks = out["comm_masks"]
    collaborators = [i for i in range(sum(record_len)) if i not in egos(record_len)]
    stacked = torch.cat(fused_inputs)
    torch.testing.assert_close(stacked[collaborators], inputs[0][collaborators] * masks[collaborators])


def test_attention_fusion_checks_channels() -> None:
    with pytest.raises(ValueError, match="channels"):
        AttentionFusion(16)(torch.randn(2, 8, 3, 3))


def test_gaussian_filter_is_fixed_and_named_as_main() -> None:
    model = PointPillarWhere2comm(small_args())
    keys = set(model.state_dict())
    assert {"fusion_net.naive_communication.gaussian_filter.weight",
            "fusion_net.naive_communication.gaussian_filter.bias"} <= keys
    conv = model.fusion_net.naive_communication.gaussian_filter
    assert not any(p.requires_grad for p in conv.parameters())
    kernel = gaussian_kernel(5, 1.0)
    assert float(kernel[2, 2]) == pytest.approx(1 / (2 * math.pi))
    assert float(kernel[2, 3]) == pytest.approx(math.exp(-0.5) / (2 * math.pi))
    torch.testing.assert_close(conv.weight[0, 0], kernel)


def test_bad_arguments_are_refused() -> None:
    with pytest.raises(ValueError, match="round"):
        Communication({"threshold": 0.01, "round": 2})
    args = small_args()
    args["compression"] = "revqom"
    with pytest.raises(ValueError, match="build_model"):
        PointPillarWhere2comm(args)


def test_backbone_fix_leaves_only_the_fusion() -> None:
    args = small_args()
    args["backbone_fix"] = True
    model = PointPillarWhere2comm(args)
    assert not any(p.requires_grad for p in model.parameters())


# ---------------------------------------------------------------------------------------
# OpenCOOD hypes, dataset and loss
# ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("name, multi_scale, bits", [("point_pillar_where2comm", True, None),
                                                     ("point_pillar_where2comm_revqom", True, 18)])
def test_shipped_hypes_build(name: str, multi_scale: bool, bits: int | None) -> None:
    hypes = load_hypes(REPO / "hypes_yaml" / f"{name}.yaml")
    assert hypes["model"]["core_method"] == "point_pillar_where2comm"
    model = build_model(hypes)
    assert type(model).__name__ == "PointPillarWhere2comm" and model.multi_scale is multi_scale
    slots = codec_slots(model)
    if bits is None:
        assert not slots and not model.compression
    else:
        assert [s.codec.bits_per_pixel for s in slots] == [bits] * 3 and not model.compression
        assert [s.codec.channels for s in slots] == [64, 128, 256]  # one codec per fused scale


def test_resolver_registers_ours_under_opencood() -> None:
    import importlib

    assert resolve_model("point_pillar_where2comm") == "revqom_plugin"  # opencoodx has none
    module = importlib.import_module("opencood.models.point_pillar_where2comm")
    assert module.PointPillarWhere2comm is PointPillarWhere2comm


@pytest.fixture(scope="module")
def batch(opv2v_root: Path) -> dict:
    return first_batch(tiny_where2comm_hypes(opv2v_root, multi_scale=False, revqom=False))


@pytest.mark.parametrize("multi_scale", [False, True])
def test_revqom_codes_what_each_scale_sends_on_opencood_batches(opv2v_root: Path, batch: dict,
                                                                multi_scale: bool) -> None:
    hypes = tiny_where2comm_hypes(opv2v_root, multi_scale=multi_scale, revqom=True)
    model = build_model(hypes)
    slots = codec_slots(model)
    levels = len(hypes["model"]["args"]["where2comm_fusion"]["num_filters"]) if multi_scale else 1
    assert len(slots) == levels and not model.compression  # one codec per fused scale, not the naive slot
    assert all(slot.sparse_input for slot in slots)
    ego = batch["ego"]
    agents = int(ego["record_len"].sum())
    assert agents == 2 and ego["pairwise_t_matrix"].dim() == 5
    model.train()
    out = model(ego)
    labels = ego["label_dict"]
    assert out["psm"].shape[-2:] == labels["pos_equal_one"].shape[1:3]
    assert {"psm", "rm", "com", "comm_masks", "revqom_losses"} <= set(out)
    for slot in slots:  # one call per sample, ego first: every agent goes through the codec
        assert [r.num_agents for r in slot.records] == [agents] and slot.last.senders == [1]
    criterion = ReVQomLoss(create_opencood_loss(hypes))
    loss = criterion(out, labels)
    assert torch.isfinite(loss)
    loss.backward()
    assert all(float(slot.codec.encoder[0].weight.grad.abs().sum()) > 0 for slot in slots)
    assert float(model.pillar_vfe.pfn_layers[0].linear.weight.grad.abs().sum()) > 0
    model.eval()
    with torch.no_grad():
        out = model(ego)
    first = slots[0].last
    assert 0.0 <= float(out["com"]) <= 1.0 and first.sent_bytes is not None and list(first.sent_bytes) == [1]
    # the finest scale sees Where2comm's selection: only the collaborator's selected pixels are sent
    mask = out["comm_masks"][1, 0]
    selected = first.selected_pixels[1]
    assert 0 <= selected <= first.height * first.width
    if (first.height, first.width) == tuple(mask.shape):
        assert selected <= int((mask > 0).sum())


def test_multi_scale_forward_loss_backward_on_opencood_batches(opv2v_root: Path, batch: dict) -> None:
    hypes = tiny_where2comm_hypes(opv2v_root, multi_scale=True, revqom=False)
    model = build_model(hypes).train()
    out = model(batch["ego"])
    assert out["psm"].shape[-2:] == batch["ego"]["label_dict"]["pos_equal_one"].shape[1:3]
    assert out["comm_masks"].shape[-2:] == out["psm"].shape[-2:]
    loss = create_opencood_loss(hypes)(out, batch["ego"]["label_dict"])
    assert torch.isfinite(loss)
    loss.backward()
    assert model.backbone.blocks[0][1].weight.grad is not None
