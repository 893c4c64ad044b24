"""V2X-ViT (`point_pillar_transformer`): fusion parts, the model, hypes files and the ReVQom slot."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest
import torch

pytest.importorskip("opencood")

from revqom_plugin.opencood.shims import apply_compat_shims  # noqa: E402

apply_compat_shims()

from revqom_plugin.opencood.builder import build_model  # noqa: E402
from revqom_plugin.opencood.stack import create_opencood_loss  # noqa: E402
from revqom_plugin.opencood.hypes import load_hypes  # noqa: E402
from revqom_plugin.opencood.loss import ReVQomLoss  # noqa: E402
from revqom_plugin.opencood.models import resolve_model  # noqa: E402
from revqom_plugin.fusion.hmsa import CavAttention, HGTCavAttention  # noqa: E402
from revqom_plugin.fusion.mswin import PyramidWindowAttention  # noqa: E402
from revqom_plugin.fusion.split_attn import SplitAttn  # noqa: E402
from revqom_plugin.fusion.v2xvit_basic import (  # noqa: E402
    STTF,
    RelTemporalEncoding,
    V2XTransformer,
)
from revqom_plugin.opencood.models.point_pillar_transformer import (  # noqa: E402
    PointPillarTransformer,
    V2XInputsWarning,
    regroup,
)
from revqom_plugin.opencood.slots import codec_slots  # noqa: E402

from support.opv2v import tiny_v2xvit_hypes, v2xvit_encoder_args  # noqa: E402
from support.batches import first_batch, synthetic_pillars  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
VOXEL = [0.4, 0.4, 4.0]
PIXEL = VOXEL[0] * 4  # metres per feature pixel at downsample rate 4


@pytest.fixture(autouse=True)
def _own_models(monkeypatch: pytest.MonkeyPatch) -> None:
    """Test our implementation even where the installed OpenCOOD (main) has its own."""
    monkeypatch.setenv("REVQOM_FORCE_OWN_MODELS", "1")


def model_args(max_cav: int = 3, dim: int = 16, compression: float = 0) -> dict:
    """``model.args`` for a 32 x 32 pillar grid -> 8 x 8 fused map (small channels)."""
    return {
        "voxel_size": list(VOXEL), "lidar_range": [-6.4, -6.4, -3.0, 6.4, 6.4, 1.0], "anchor_number": 2,
        "max_cav": max_cav, "compression": compression, "backbone_fix": False,
        "pillar_vfe": {"use_norm": True, "with_distance": False, "use_absolute_xyz": True, "num_filters": [16]},
        "point_pillar_scatter": {"num_features": 16, "grid_size": np.array([32, 32, 1])},
        "base_bev_backbone": {"layer_nums": [1, 1, 1], "layer_strides": [2, 2, 2], "num_filters": [16, 16, 16],
                              "upsample_strides": [1, 2, 4], "num_upsample_filter": [8, 8, 8]},
        "shrink_header": {"kernal_size": [3], "stride": [2], "padding": [1], "dim": [dim], "input_dim": 24},
        "transformer": {"encoder": v2xvit_encoder_args(dim)},
    }


def synthetic_batch(record_len: list[int], seed: int = 0) -> dict:
    """Random pillars on the 32 x 32 grid of :func:`model_args`."""
    return synthetic_pillars(record_len, grid=32, pillars=40, points=4, seed=seed)


#: parameters main builds but never uses (``V2XTEncoder.prior_feed``) and the fixed sinusoid
#: table of the delay encoding (``requires_grad=False``): they get no gradient
UNUSED = ("prior_feed.",)
FIXED = ("rte.emb.emb.weight",)


def trained(name: str) -> bool:
    """A parameter that training updates (everything but UNUSED and FIXED)."""
    return not any(part in name for part in UNUSED) and not name.endswith(FIXED)


def fusion_inputs(b: int = 2, l: int = 4, h: int = 8, w: int = 8, dim: int = 16) -> tuple:
    x = torch.randn(b, l, h, w, dim + 3)
    x[..., -3:] = 0.0
    mask = torch.ones(b, l, dtype=torch.long)
    mask[0, 2:] = 0  # sample 0: ego and one collaborator; the others: every agent
    return x, mask, torch.eye(4).repeat(b, l, 1, 1)


# --------------------------------------------------------------------------------------
# fusion parts
# --------------------------------------------------------------------------------------


@pytest.mark.parametrize("use_hetero", [True, False])
def test_padding_agents_do_not_change_the_ego_output(use_hetero: bool) -> None:
    args = v2xvit_encoder_args()
    args["cav_att_config"]["use_hetero"] = use_hetero
    fusion = V2XTransformer({"encoder": args}).eval()
    x, mask, scm = fusion_inputs()
    x[0, 1, ..., -1] = 1.0  # the real collaborator of sample 0 is infrastructure, 2 frames late
    x[0, 1, ..., -2] = 2.0
    with torch.no_grad():
        out = fusion(x, mask, scm)
        assert out.shape == (2, 8, 8, 16)
        other = x.clone()
        other[0, 2:] = torch.randn(2, 8, 8, 19) * 100  # features and priors of the padding agents
        other[0, 3] = float("nan")
        other_scm = scm.clone()
        other_scm[0, 2, :2, 3] = torch.tensor([5.0, -3.0])
        assert torch.equal(fusion(other, mask, other_scm)[0], out[0])
        # a real collaborator does matter: features, node type and time delay
        for change in ("features", "infra", "delay") if use_hetero else ("features", "delay"):
            moved = x.clone()
            if change == "features":
                moved[0, 1, ..., :4] += 1.0
            else:
                moved[0, 1, ..., -1 if change == "infra" else -2] = 0.0
            assert not torch.allclose(fusion(moved, mask, scm)[0], out[0]), change


@pytest.mark.parametrize("fusion_method", ["split_attn", "naive"])
def test_fusion_forward_backward_for_1_to_max_cav_agents(fusion_method: str) -> None:
    fusion = V2XTransformer({"encoder": v2xvit_encoder_args(fusion_method=fusion_method, windows=(2, 4, 8))})
    max_cav = 4
    for agents in range(1, max_cav + 1):
        x, _, scm = fusion_inputs(b=1, l=max_cav)
        x.requires_grad_(True)
        mask = (torch.arange(max_cav) < agents).long()[None]
        scm[0, 1:, 0, 3] = PIXEL  # every collaborator moved by one pixel
        fusion.zero_grad()
        out = fusion(x, mask, scm)
        assert out.shape == (1, 8, 8, 16) and torch.isfinite(out).all()
        out.square().mean().backward()
        assert x.grad[0, :agents].abs().sum() > 0
        assert x.grad[0, agents:].abs().sum() == 0, "no gradient may reach padding agents"
        grads = {n: p.grad for n, p in fusion.named_parameters()}
        assert all(g is not None and torch.isfinite(g).all() for n, g in grads.items() if trained(n))
        assert all(g is None for n, g in grads.items() if not trained(n))
        assert any(n.endswith(FIXED) for n in grads) and any(UNUSED[0] in n for n in grads)


def test_sttf_identity_translation_rotation_and_ego() -> None:
    sttf = STTF({"voxel_size": VOXEL, "downsample_rate": 4})
    x = torch.randn(1, 3, 8, 8, 5)
    eye = torch.eye(4).repeat(1, 3, 1, 1)
    assert torch.equal(sttf(x, None, eye), x), "identity corrections must leave the maps untouched"
    bump = torch.zeros(1, 3, 8, 8, 1)
    bump[0, :, 3, 5] = 1.0  # row 3, column 5 of every agent
    scm = eye.clone()
    scm[0, 0, :2, 3] = torch.tensor([10.0, 10.0])  # the ego is never warped
    scm[0, 1, :2, 3] = torch.tensor([-2 * PIXEL, PIXEL])  # x: 2 columns left, y: 1 row down
    angle = np.pi / 2
    scm[0, 2, :2, :2] = torch.tensor([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
    out = sttf(bump, None, scm)[0, ..., 0]
    assert torch.equal(out[0], bump[0, 0, ..., 0])
    expected = torch.zeros(8, 8)
    expected[4, 3] = 1.0
    torch.testing.assert_close(out[1], expected, atol=1e-5, rtol=0)
    # offset from the centre (3.5, 3.5): (x=+1.5, y=-0.5) -> rotated by 90 deg: (+0.5, +1.5)
    expected = torch.zeros(8, 8)
    expected[5, 4] = 1.0
    torch.testing.assert_close(out[2], expected, atol=1e-5, rtol=0)
    roi = sttf.roi_mask((1, 3, 8, 8, 1), torch.tensor([[1, 1, 0]]), scm)[0]  # [H, W, L]
    assert roi[..., 0].all() and not roi[..., 2].any()
    assert not roi[:, 6:, 1].any() and not roi[0, :, 1].any() and roi[1:, :6, 1].all()


def test_hetero_attention_uses_node_and_edge_types() -> None:
    attention = HGTCavAttention(16, heads=2, dim_head=8, dropout=0.0)
    assert attention.relation_att.shape == (4, 2, 8, 8)
    x = torch.randn(1, 2, 4, 4, 16)
    mask = torch.ones(1, 4, 4, 2, dtype=torch.bool)
    vehicle, infra = torch.zeros(1, 2, 3), torch.zeros(1, 2, 3)
    infra[0, 1, 2] = 1.0
    assert attention.node_types(infra).tolist() == [[0, 1]]
    assert not torch.allclose(attention(x, mask, vehicle), attention(x, mask, infra))
    homogeneous = HGTCavAttention(16, heads=2, num_types=1, dim_head=8)
    assert homogeneous.node_types(infra).tolist() == [[0, 0]]


def test_hetero_attention_has_main_s_layers_and_maths() -> None:
    """One nn.Linear per node type (main's names); score q^T W_att k, message W_msg^T v."""
    heads, d, dim = 2, 4, 8
    attention = HGTCavAttention(dim, heads=heads, dim_head=d, dropout=0.0)
    shapes = {k: tuple(v.shape) for k, v in attention.state_dict().items()}
    assert list(shapes)[:2] == ["relation_att", "relation_msg"]
    for kind in ("k", "q", "v"):
        for t in (0, 1):
            assert shapes[f"{kind}_linears.{t}.weight"] == (heads * d, dim)
    assert shapes["a_linears.1.weight"] == (dim, heads * d) and len(shapes) == 2 + 4 * 2 * 2
    x = torch.randn(1, 3, 1, 2, dim)
    prior = torch.zeros(1, 3, 3)
    prior[0, 2, 2] = 1.0  # agent 2 is infrastructure
    mask = torch.ones(1, 1, 2, 3, dtype=torch.bool)
    mask[0, 0, 1, 1] = False  # agent 1 is no key at pixel (0, 1)
    with torch.no_grad():
        out = attention(x, mask, prior)
        types = [0, 0, 1]
        expected = torch.zeros_like(out)
        for p in range(2):
            for i in range(3):
                q = attention.q_linears[types[i]](x[0, i, 0, p]).view(heads, d)
                heads_out = []
                for m in range(heads):
                    scores, messages = [], []
                    for j in range(3):
                        e = types[i] * 2 + types[j]
                        k = attention.k_linears[types[j]](x[0, j, 0, p]).view(heads, d)[m]
                        v = attention.v_linears[types[j]](x[0, j, 0, p]).view(heads, d)[m]
                        scores.append(q[m] @ attention.relation_att[e, m] @ k * d ** -0.5)
                        messages.append(attention.relation_msg[e, m].T @ v)
                    scores = torch.stack(scores)
                    scores[~mask[0, 0, p]] = -float("inf")
                    heads_out.append(scores.softmax(0) @ torch.stack(messages))
                expected[0, i, 0, p] = attention.a_linears[types[i]](torch.cat(heads_out))
        torch.testing.assert_close(out, expected, atol=1e-5, rtol=1e-5)


def test_cav_attention_for_use_hetero_false_has_main_s_names() -> None:
    fusion = V2XTransformer({"encoder": {**v2xvit_encoder_args(), "cav_att_config": {
        **v2xvit_encoder_args()["cav_att_config"], "use_hetero": False}}})
    attention = fusion.encoder.layers[0][0].layers[0][0].fn
    assert isinstance(attention, CavAttention)
    assert {k: tuple(v.shape) for k, v in attention.state_dict().items()} == {
        "to_qkv.weight": (48, 16), "to_out.0.weight": (16, 16), "to_out.0.bias": (16,)}


def test_window_position_bias_is_one_table_for_all_heads_indexed_like_main() -> None:
    w = 4
    attention = PyramidWindowAttention(16, [2, 4], [8, 4], 0.0, [w, 2])
    names = {k: tuple(v.shape) for k, v in attention.state_dict().items()}
    assert names["pwmsa.0.pos_embedding"] == (2 * w - 1, 2 * w - 1)
    assert names["pwmsa.1.pos_embedding"] == (3, 3)
    assert "split_attn.fc1.weight" in names and "split_attn.fc2.weight" in names
    branch = attention.pwmsa[0]
    bias = branch.position_bias()
    assert bias.shape == (w * w, w * w)
    for i in range(w * w):  # query i, key j: table entry at (row_j - row_i, col_j - col_i) + w - 1
        for j in range(w * w):
            dr, dc = j // w - i // w, j % w - i % w
            assert bias[i, j] == branch.pos_embedding[dr + w - 1, dc + w - 1]
    free = PyramidWindowAttention(16, [2], [8], 0.0, [w], relative_pos_embedding=False)
    assert tuple(free.pwmsa[0].pos_embedding.shape) == (w * w, w * w)


def test_temporal_encoding_and_split_attention_shapes() -> None:
    rte = RelTemporalEncoding(16, RTE_ratio=2)
    assert rte.index(torch.tensor([0.0, 1.0, 2.4, 1000.0])).tolist() == [0, 2, 5, 99]
    assert rte(torch.tensor([[0.0, 3.0]])).shape == (1, 2, 16)
    # main's names (emb.weight, lin), but the sinusoid table stays fixed
    assert set(dict(rte.named_parameters())) == {"emb.weight", "lin.weight", "lin.bias"}
    assert not rte.emb.weight.requires_grad and rte.lin.weight.requires_grad
    assert torch.equal(rte.table[0, 0::2], torch.zeros(8)) and torch.allclose(rte.table[0, 1::2], torch.full((8,), 0.25))
    rte(torch.tensor([[1.0, 3.0]])).sum().backward()
    assert rte.emb.weight.grad is None and rte.lin.weight.grad is not None
    split = SplitAttn(16, 3)
    branches = [torch.randn(2, 3, 4, 4, 16) for _ in range(3)]
    assert split(branches).shape == (2, 3, 4, 4, 16)
    with pytest.raises(ValueError, match="expected 3 branches"):
        split(branches[:2])


def test_window_sizes_must_divide_the_map() -> None:
    attention = PyramidWindowAttention(16, [2, 2, 1], [8, 8, 16], 0.0, [4, 8, 16])
    assert attention(torch.randn(1, 1, 16, 32, 16)).shape == (1, 1, 16, 32, 16)
    with pytest.raises(ValueError, match=r"divisible by every window size \[4, 8, 16\].*H=8, W=32"):
        attention(torch.randn(1, 1, 8, 32, 16))
    fusion = V2XTransformer({"encoder": v2xvit_encoder_args(windows=(4,))})
    with pytest.raises(ValueError, match="largest window being 4"):
        fusion(torch.randn(1, 2, 6, 8, 19), torch.ones(1, 2), torch.eye(4).repeat(1, 2, 1, 1))
    with pytest.raises(ValueError, match="same length"):
        PyramidWindowAttention(16, [2, 2], [8], 0.0, [4, 8])
    with pytest.raises(ValueError, match="fusion_method"):
        PyramidWindowAttention(16, [2], [8], 0.0, [4], fusion_method="max")


def test_bad_fusion_inputs_and_configs() -> None:
    fusion = V2XTransformer({"encoder": v2xvit_encoder_args()})
    x, mask, scm = fusion_inputs()
    no_ego = mask.clone()
    no_ego[0, 0] = 0
    with pytest.raises(ValueError, match="ego"):
        fusion(x, no_ego, scm)
    with pytest.raises(ValueError, match="16\\+3"):
        fusion(x[..., :-1], mask, scm)
    with pytest.raises(ValueError, match="spatial_correction_matrix"):
        fusion(x, mask, scm[:, :2])
    bad = v2xvit_encoder_args()
    bad["pwindow_att_config"]["dim"] = 32
    with pytest.raises(ValueError, match="must be equal"):
        V2XTransformer({"encoder": bad})
    with pytest.raises(ValueError, match="must equal the feature channels"):
        PointPillarTransformer({**model_args(), "transformer": {"encoder": v2xvit_encoder_args(dim=32)}})


# --------------------------------------------------------------------------------------
# the model on synthetic voxels
# --------------------------------------------------------------------------------------


def test_regroup_pads_and_masks() -> None:
    features = torch.arange(4.0).view(4, 1, 1, 1)
    grouped, mask = regroup(features, torch.tensor([1, 3]), 3)
    assert grouped.shape == (2, 3, 1, 1, 1)
    assert grouped.flatten().tolist() == [0, 0, 0, 1, 2, 3]
    assert mask.tolist() == [[True, False, False], [True, True, True]]
    with pytest.raises(ValueError, match="max_cav=3"):
        regroup(torch.zeros(4, 1, 1, 1), [4], 3)
    with pytest.raises(ValueError, match="adds up"):
        regroup(features, [1, 2], 3)


@pytest.mark.parametrize("record_len", [[1], [3, 1], [1, 2, 3]])
def test_model_forward_backward(record_len: list[int]) -> None:
    model = PointPillarTransformer(model_args(max_cav=3))
    batch = synthetic_batch(record_len)
    batch["prior_encoding"] = torch.zeros(len(record_len), 3, 3)
    batch["spatial_correction_matrix"] = torch.eye(4).repeat(len(record_len), 3, 1, 1)
    out = model(batch)
    assert set(out) == {"psm", "rm"}
    assert out["psm"].shape == (len(record_len), 2, 8, 8) and out["rm"].shape == (len(record_len), 14, 8, 8)
    (out["psm"].mean() + out["rm"].mean()).backward()
    for name in ("pillar_vfe", "shrink_conv", "fusion_net", "cls_head"):
        grads = [p.grad for n, p in model.named_parameters() if n.startswith(name) and trained(n)]
        assert grads and all(g is not None for g in grads), name
    with pytest.raises(ValueError, match="max_cav=3"):
        model(synthetic_batch([4]))


def test_missing_prior_and_correction_default_with_one_warning() -> None:
    model = PointPillarTransformer(model_args(max_cav=3)).eval()
    batch = synthetic_batch([2, 1])
    with torch.no_grad():
        with pytest.warns(V2XInputsWarning) as record:
            defaulted = model(batch)
        messages = " ".join(str(w.message) for w in record)
        assert "'prior_encoding'" in messages and "'spatial_correction_matrix'" in messages
        with warnings.catch_warnings():
            warnings.simplefilter("error", V2XInputsWarning)
            model(batch)  # only once per model
        prior, correction = model.prior_and_correction(batch, 2, torch.device("cpu"))
        assert torch.equal(prior, torch.zeros(2, 3, 3)) and torch.equal(correction, torch.eye(4).repeat(2, 3, 1, 1))
        explicit = model({**batch, "prior_encoding": torch.zeros(2, 3, 3),
                          "spatial_correction_matrix": torch.eye(4, dtype=torch.float64).repeat(2, 3, 1, 1)})
        assert torch.equal(explicit["psm"], defaulted["psm"]) and torch.equal(explicit["rm"], defaulted["rm"])
        # fewer than max_cav entries are padded; the number of padding agents does not matter
        short = model({**batch, "prior_encoding": torch.zeros(2, 2, 3)})
        assert torch.equal(short["psm"], defaulted["psm"])
        model.max_cav = 5  # (other tensor shapes: equal up to summation order)
        torch.testing.assert_close(model(batch)["psm"], defaulted["psm"], rtol=1e-5, atol=1e-6)
        with pytest.raises(ValueError, match="prior_encoding must be"):
            model({**batch, "prior_encoding": torch.zeros(2, 6, 3)})


def test_compression_number_and_backbone_fix() -> None:
    model = PointPillarTransformer({**model_args(compression=2), "backbone_fix": True})
    assert model.compression and model.naive_compressor.encoder[0].out_channels == 8
    frozen = ("pillar_vfe", "backbone", "shrink_conv", "naive_compressor", "cls_head", "reg_head")
    for name, parameter in model.named_parameters():
        assert parameter.requires_grad == (not name.startswith(frozen) and not name.endswith(FIXED)), name
    with pytest.raises(ValueError, match="build_model"):
        PointPillarTransformer(model_args(compression="revqom"))


# --------------------------------------------------------------------------------------
# hypes files, builder, OpenCOOD dataset batch and loss
# --------------------------------------------------------------------------------------


def test_main_format_hypes_build_through_the_builder(opv2v_root: Path) -> None:
    import opencood.models

    hypes = tiny_v2xvit_hypes(opv2v_root)
    model = build_model(hypes)
    assert resolve_model("point_pillar_transformer") == "revqom_plugin"
    assert isinstance(model, PointPillarTransformer)
    assert opencood.models.point_pillar_transformer.PointPillarTransformer is PointPillarTransformer
    assert model.compression is False and not codec_slots(model)


def test_revqom_codec_in_the_naive_compressor_slot(opv2v_root: Path) -> None:
    hypes = tiny_v2xvit_hypes(opv2v_root, codebook_size=16, num_stages=2, channel_reduction_ratio=8)
    model = build_model(hypes)
    (slot,) = codec_slots(model)
    assert model.naive_compressor is slot and model.compression is True
    assert slot.codec.channels == 32 and slot.codec.reduced_channels == 4
    criterion = ReVQomLoss(create_opencood_loss(hypes))
    assert type(criterion.task_loss).__name__ == "PointPillarLoss"
    batch = first_batch(hypes)["ego"]
    # OpenCOOD main's collate provides both (then no warning), opencoodx's neither
    from_main = "prior_encoding" in batch
    assert ("spatial_correction_matrix" in batch) == from_main
    model.train()
    if from_main:
        with warnings.catch_warnings():
            warnings.simplefilter("error", V2XInputsWarning)
            output = model(batch)
    else:
        with pytest.warns(V2XInputsWarning):
            output = model(batch)
    assert {"psm", "rm", "revqom_losses"} <= set(output)
    assert output["psm"].shape == (1, 2, 32, 32) and output["rm"].shape == (1, 14, 32, 32)
    record = slot.last
    assert record.num_agents == int(batch["record_len"].sum()) == 2, "every agent, ego included, is coded"
    assert (record.channels, record.height, record.width) == (32, 32, 32)
    loss = criterion(output, batch["label_dict"])
    assert torch.isfinite(loss)
    loss.backward()
    assert float(slot.codec.encoder[0].weight.grad.abs().sum()) > 0
    fusion_grads = [p.grad for n, p in model.fusion_net.named_parameters() if trained(n)]
    assert all(g is not None for g in fusion_grads)
    model.eval()
    with torch.no_grad():
        model(batch)
    assert slot.last.sent_bytes is not None and list(slot.last.sent_bytes) == [1]  # the collaborator sends


@pytest.mark.parametrize("name", ["point_pillar_transformer", "point_pillar_transformer_revqom"])
def test_shipped_hypes_load_and_build(name: str) -> None:
    hypes = load_hypes(REPO / "hypes_yaml" / f"{name}.yaml")
    args = hypes["model"]["args"]
    assert hypes["model"]["core_method"] == "point_pillar_transformer"
    assert args["transformer"]["encoder"]["pwindow_att_config"]["window_size"] == [4, 8, 16]
    assert "wild_setting" in hypes and hypes["fusion"]["args"]["cur_ego_pose_flag"] is False
    # 704 x 192 pillars at stride 4: 176 x 48, divisible by the largest window
    assert list(args["point_pillar_scatter"]["grid_size"]) == [704, 192, 1]
    model = build_model(hypes)
    assert isinstance(model, PointPillarTransformer)
    assert model.fusion_net.encoder.dim == 256 and len(model.fusion_net.encoder.layers) == 3
    if name.endswith("revqom"):
        (slot,) = codec_slots(model)
        assert slot.codec.channels == 256 and slot.codec.bits_per_pixel == 18
        assert args["revqom"]["ema_alpha"] == 0.8
    else:
        assert not codec_slots(model) and model.compression is False
