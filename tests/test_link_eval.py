"""Evaluation through a link: stage prefix, entropy coding and tile packet loss."""

from __future__ import annotations

import copy
import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from revqom_plugin.bitstream import OVERHEAD_BYTES_V2, message_size
from revqom_plugin.codec import PLAIN_LINK, Link, ReVQomCodec, feature_content
from revqom_plugin.opencood.slots import CodecSlot

K, N_Q, H, W = 16, 3, 32, 32


def blob_features(seed: int, agents: int = 3) -> torch.Tensor:
    """[agents, 16, H, W]: mostly empty BEV maps with a few bright blobs (skewed code usage)."""
    generator = torch.Generator().manual_seed(seed)
    features = torch.zeros(agents, 16, H, W)
    for agent in range(agents):
        for _ in range(4):
            r, c = torch.randint(0, H - 6, (2,), generator=generator).tolist()
            features[agent, :, r : r + 6, c : c + 6] = torch.rand(16, 1, 1, generator=generator) * 3
    return features


@pytest.fixture()
def slot() -> CodecSlot:
    codec = ReVQomCodec(channels=16, reduction=4, codebook_size=K, num_stages=N_Q)
    codec.eval()
    slot = CodecSlot(codec).eval()
    slot.wire.fit_entropy_tables([codec.encode(blob_features(seed)) for seed in range(16)])
    return slot


def forward(slot: CodecSlot, link: Link, features: torch.Tensor) -> torch.Tensor:
    slot.link = link
    with torch.no_grad():
        return slot(features)


def test_link_validation() -> None:
    assert Link().to_dict() == {"coding": None, "num_stages": None, "tile_loss": 0.0, "tile_size": 8, "seed": 0,
                                "max_bytes": None, "fill": "stages", "priority": "codes", "bundle_bytes": None}
    assert Link() == PLAIN_LINK and PLAIN_LINK.version == 1 and not PLAIN_LINK.tiled
    assert Link(coding="fixed").version == Link(num_stages=1).version == Link(tile_loss=0.1).version == 2
    assert Link(max_bytes=500).version == 2 and Link(max_bytes=500).tiled
    for bad, match in (({"coding": "huffman"}, "coding"), ({"num_stages": 0}, "num_stages"),
                       ({"tile_loss": 1.0}, "tile_loss"), ({"tile_loss": -0.1}, "tile_loss"),
                       ({"tile_size": 0}, "tile_size"), ({"seed": -1}, "seed"), ({"max_bytes": 0}, "max_bytes"),
                       ({"fill": "pixels"}, "fill"), ({"priority": "random"}, "priority")):
        with pytest.raises(ValueError, match=match):
            Link(**bad)


def test_slot_prefix_and_entropy_coding(slot: CodecSlot) -> None:
    features = blob_features(100)
    keys = set(slot.state_dict())
    plain = forward(slot, PLAIN_LINK, features)
    plain_codes = slot.last.indices
    v1 = message_size(N_Q, H, W, K)
    assert slot.last.sent_bytes == {1: v1, 2: v1} and set(slot.state_dict()) == keys  # the ego (row 0) never sends
    assert slot.last.senders == [1, 2]

    fixed = forward(slot, Link(coding="fixed"), features)
    record = slot.last
    v2 = OVERHEAD_BYTES_V2 + H * W * N_Q * 4 // 8
    assert record.sent_bytes == {1: v2, 2: v2}
    assert record.packets_sent == 2 and record.packets_lost == 0 and record.valid is None
    assert record.encode_seconds > 0 and record.decode_seconds > 0
    # same codes, each map decoded on its own: the same features, whatever the message format
    assert torch.equal(record.indices, plain_codes) and torch.equal(fixed, plain)

    entropy = forward(slot, Link(coding="entropy"), features)
    assert torch.equal(entropy, fixed) and torch.equal(slot.last.indices, record.indices)
    assert all(slot.last.sent_bytes[row] < record.sent_bytes[row] for row in (1, 2))

    prefix = forward(slot, Link(num_stages=1), features)
    one_stage = OVERHEAD_BYTES_V2 + H * W * 4 // 8
    assert slot.last.sent_bytes == {1: one_stage, 2: one_stage}
    assert slot.last.indices.shape == (3, N_Q, H, W) and slot.last.bits_per_pixel == 4.0
    assert torch.equal(prefix[0], fixed[0]) and not torch.equal(prefix[1:], fixed[1:])
    assert torch.equal(prefix[1:], slot.codec.decode(slot.last.indices[1:, :1]))
    with pytest.raises(ValueError, match="num_stages"):
        forward(slot, Link(num_stages=N_Q + 1), features)


def test_slot_tile_loss_falls_back_to_ego(slot: CodecSlot) -> None:
    features = blob_features(101)
    link = Link(coding="entropy", tile_loss=0.5, tile_size=8, seed=3)
    out = forward(slot, link, features)
    record, tiles = slot.last, (H // 8) * (W // 8)
    valid = record.valid
    assert valid.shape == (3, H, W) and bool(valid[0].all())
    assert record.packets_sent == 2 * tiles and 0 < record.packets_lost < 2 * tiles
    assert int((~valid[1:]).sum()) == record.packets_lost * 8 * 8
    lost = ~valid[1:]
    ego = out[0].expand_as(out[1:])
    assert torch.equal(out[1:].permute(0, 2, 3, 1)[lost], ego.permute(0, 2, 3, 1)[lost])
    assert not torch.equal(out[1:].permute(0, 2, 3, 1)[~lost], ego.permute(0, 2, 3, 1)[~lost])
    lossless = forward(slot, Link(coding="entropy", tile_size=8), features)
    assert torch.equal(out[0], lossless[0])
    # bytes sent are counted before loss: one packet per tile, all of them; the ego sends nothing
    assert set(record.sent_bytes) == {1, 2} and min(record.sent_bytes.values()) > 0

    slot.frames = 0
    again = forward(slot, link, features)
    assert torch.equal(again, out) and torch.equal(slot.last.valid, valid)  # loss pattern per (seed, frame)
    forward(slot, Link(tile_loss=0.999, tile_size=8), features)
    assert slot.last.packets_lost == 2 * tiles and not bool(slot.last.valid[1:].any())

    slot.keep_ego_features, slot.frames = True, 0  # the ego keeps its own map; lost pixels fall back to it
    slot.ego_rows = torch.tensor([0])
    own = forward(slot, link, features)
    assert torch.equal(own[0], features[0]) and torch.equal(own[1:].permute(0, 2, 3, 1)[~lost],
                                                            out[1:].permute(0, 2, 3, 1)[~lost])
    assert torch.equal(own[1:].permute(0, 2, 3, 1)[lost], features[0].expand_as(own[1:]).permute(0, 2, 3, 1)[lost])


def test_slot_byte_budget_sends_the_chosen_tiles_and_the_rest_falls_back_to_ego(slot: CodecSlot) -> None:
    features = blob_features(103)
    forward(slot, Link(coding="fixed", tile_size=8, tile_loss=1e-9), features)  # every tile, nothing lost
    tiles, full = (H // 8) * (W // 8), slot.last.sent_bytes[1]
    for priority in ("codes", "features"):
        arrived = {}
        for fill in ("stages", "tiles"):
            link = Link(coding="fixed", tile_size=8, max_bytes=full // 3, fill=fill, priority=priority)
            out = forward(slot, link, features)
            record = slot.last
            assert all(0 < sent <= full // 3 for sent in record.sent_bytes.values())
            assert record.packets_lost == 0 and record.packets_sent < 2 * tiles
            valid = record.valid[1:]
            assert bool(valid.any()) and not bool(valid.all())
            ego = out[0].expand_as(out[1:]).permute(0, 2, 3, 1)
            assert torch.equal(out[1:].permute(0, 2, 3, 1)[~valid], ego[~valid])  # unsent pixels: the ego's
            arrived[fill] = int(valid.sum())
        assert arrived["tiles"] < arrived["stages"]  # whole tiles at full depth cover fewer pixels than stage 0
    # the sender's features rank the tiles: the blobs (the only non-empty pixels) go first
    link = Link(coding="fixed", tile_size=8, max_bytes=full // 4, fill="tiles", priority="features")
    forward(slot, link, features)
    content = features[1:].abs().sum(dim=1) > 0
    sent = slot.last.valid[1:]
    assert int((content & sent).sum()) / int(content.sum()) > int(sent.sum()) / sent.numel()
    with pytest.raises(ValueError, match="features must be"):
        feature_content(features[0])
    flat = feature_content(torch.ones(2, 16, H, W))
    assert flat.shape == (2, H, W) and float(flat.abs().max()) == 0.0


def test_slot_bypass_passes_raw_maps_in_eval_only(slot: CodecSlot) -> None:
    features = blob_features(102)
    coded = forward(slot, PLAIN_LINK, features)
    assert not torch.equal(coded, features)
    slot.bypass = "all"
    out = forward(slot, PLAIN_LINK, features)
    assert out is features  # unchanged, not even copied
    record = slot.last
    assert record.bits_per_pixel == 32.0 * 16 and record.senders == [1, 2]
    assert record.indices is None and record.sent_bytes is None  # no codes, no messages
    slot.bypass = "collaborators"  # the ego's map as coded in the loop, the collaborators' raw
    out = forward(slot, PLAIN_LINK, features)
    assert torch.equal(out[0], coded[0]) and torch.equal(out[1:], features[1:])
    assert slot.last.bits_per_pixel == 32.0 * 16 and slot.last.senders == [1, 2]
    slot.bypass = "ego"
    with pytest.raises(ValueError, match="all, collaborators"):
        forward(slot, PLAIN_LINK, features)
    slot.bypass = "all"
    slot.train()
    with pytest.raises(RuntimeError, match="evaluation diagnostic"):
        slot(features)


# --------------------------------------------------------------------------------------
# Through inference.evaluate on a tiny trained F-Cooper + ReVQom (2 collaborators)
# --------------------------------------------------------------------------------------

FAST = ["--epochs", "1", "--max_batches", "1", "--num_workers", "0", "--device", "cpu", "--no_validation"]
AP_KEYS = ("ap30", "ap50", "ap70", "ap30_per_frame", "ap50_per_frame", "ap70_per_frame")
PLAIN_KEYS = {"method", "codec", "K", "n_q", "nominal_bits_per_pixel", *AP_KEYS, "bits_per_pixel",
              "bytes_per_agent_frame", "raw_bytes_per_agent_frame", "compression_ratio", "transmitting_agent_frames",
              "dense_message_bytes_per_agent_frame", "num_frames", "checkpoint", "seconds_per_frame", "dataset", "gt_range",
              "frame_seed", "score_threshold", "visibility_subsets_version",
              "ap30_ci95", "ap50_ci95", "ap70_ci95"}


@pytest.fixture(scope="module")
def model_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    pytest.importorskip("opencood")
    pytest.importorskip("open3d")
    from support.opv2v import tiny_hypes, write_tiny_opv2v

    from revqom_plugin.opencood import train
    from revqom_plugin.opencood.shims import apply_compat_shims
    from revqom_plugin.opencood.hypes import save_hypes

    apply_compat_shims()
    base = tmp_path_factory.mktemp("link")
    write_tiny_opv2v(base / "data", "train", scenarios=1, frames=2, cavs=3, seed=3)
    write_tiny_opv2v(base / "data", "validate", scenarios=1, frames=2, cavs=3, seed=4)
    hypes = copy.deepcopy(tiny_hypes("point_pillar_fcooper", base / "data"))
    hypes["train_params"]["batch_size"] = 1
    hypes["model"]["args"]["compression"] = "revqom"
    hypes["model"]["args"]["revqom"] = {"codebook_size": K, "num_stages": N_Q}
    save_hypes(hypes, base / "revqom.yaml")
    out = base / "model"
    assert train.main(["--hypes_yaml", str(base / "revqom.yaml"), "--out", str(out), *FAST]) == 0
    return out


def run(model_dir: Path, link: Link = PLAIN_LINK, **options: object) -> dict:
    from revqom_plugin.opencood import inference

    return inference.evaluate(str(model_dir), num_workers=0, device_name="cpu", link=link, **options)


def test_evaluate_prefix_entropy_and_plain(model_dir: Path) -> None:
    plain = run(model_dir)
    pixels = plain["raw_bytes_per_agent_frame"] * 8 / (32 * 256)  # H * W of the 64 x 64 map
    assert pixels == 64 * 64 and plain["transmitting_agent_frames"] == 4
    assert plain["bytes_per_agent_frame"] == message_size(N_Q, 64, 64, K)
    assert 0 < plain["index_entropy_bits_per_pixel"] <= plain["nominal_bits_per_pixel"]
    assert set(plain) == PLAIN_KEYS | {"index_entropy_bits_per_pixel", "top_code_share_per_stage",
                                       "codes_used_per_stage"}  # no link keys on the plain link
    assert len(plain["top_code_share_per_stage"]) == N_Q and all(0 < s <= 1 for s in plain["top_code_share_per_stage"])
    assert all(1 <= used <= K for used in plain["codes_used_per_stage"])
    written = json.loads((model_dir / "eval_summary.json").read_text())
    assert set(written) == set(plain) and all(written[k] == plain[k] or math.isnan(plain[k]) for k in AP_KEYS)
    again = run(model_dir, tag="again")  # each frame's point shuffle is seeded: a rerun repeats exactly
    assert all(again[k] == plain[k] or (math.isnan(again[k]) and math.isnan(plain[k])) for k in AP_KEYS)
    np.testing.assert_equal(again["ap50_ci95"], plain["ap50_ci95"])  # the bootstrap is seeded too
    assert again["index_entropy_bits_per_pixel"] == plain["index_entropy_bits_per_pixel"]

    fixed = run(model_dir, Link(num_stages=1), tag="s1_fixed")
    message = OVERHEAD_BYTES_V2 + math.ceil(pixels * 4 / 8)
    assert fixed["bytes_per_agent_frame"] == message < plain["bytes_per_agent_frame"]
    assert fixed["bits_per_pixel"] == pytest.approx(8 * message / pixels)
    assert fixed["packets_sent"] == 4 and fixed["packets_lost"] == 0 and fixed["lost_fraction"] == 0.0
    assert fixed["link"]["num_stages"] == 1 and fixed["encode_ms_per_message"] > 0
    assert fixed["index_entropy_bits_per_pixel"] <= 4.0  # one stage of log2 K = 4 bits
    assert json.loads((model_dir / "eval_summary_s1_fixed.json").read_text())["link"] == fixed["link"]
    assert (model_dir / "eval_s1_fixed.yaml").is_file()
    assert json.loads((model_dir / "eval_summary.json").read_text()) == written  # not overwritten

    with pytest.raises(ValueError, match="table_frames"):
        run(model_dir, Link(coding="entropy", num_stages=1))
    entropy = run(model_dir, Link(coding="entropy", num_stages=1), table_frames=2, tag="s1_entropy")
    assert entropy["table_frames"] == 2
    assert entropy["bytes_per_agent_frame"] < fixed["bytes_per_agent_frame"]
    assert entropy["index_entropy_bits_per_pixel"] == fixed["index_entropy_bits_per_pixel"]  # same codes
    assert entropy["table_entropy_bits_per_pixel"] >= entropy["index_entropy_bits_per_pixel"]
    for key in AP_KEYS:  # identical codes decode to identical features: identical detections
        assert entropy[key] == fixed[key] or (math.isnan(entropy[key]) and math.isnan(fixed[key]))


def test_cli_tile_loss(model_dir: Path) -> None:
    from revqom_plugin.opencood import inference

    assert inference.main(["--model_dir", str(model_dir), "--num_workers", "0", "--device", "cpu",
                           "--coding", "auto", "--table_frames", "1", "--tile_loss", "0.5", "--tile_size", "8",
                           "--loss_seed", "1", "--tag", "loss50"]) == 0
    summary = json.loads((model_dir / "eval_summary_loss50.json").read_text())
    assert summary["link"] == {"coding": "auto", "num_stages": None, "tile_loss": 0.5, "tile_size": 8, "seed": 1,
                               "max_bytes": None, "fill": "stages", "priority": "codes", "bundle_bytes": None}
    assert summary["packets_sent"] == 4 * (64 // 8) ** 2  # 4 collaborator maps of 64 tiles
    assert 0 < summary["packets_lost"] < summary["packets_sent"]
    assert summary["lost_fraction"] == pytest.approx(0.5, abs=0.15)
    assert all(math.isnan(summary[k]) or 0.0 <= summary[k] <= 1.0 for k in AP_KEYS)
    assert "table_entropy_bits_per_pixel" in summary and summary["decode_ms_per_message"] > 0
    assert summary["arrived_pixel_fraction"] == pytest.approx(1 - summary["lost_fraction"])  # equal tiles


def test_cli_byte_budget(model_dir: Path) -> None:
    from revqom_plugin.opencood import inference

    whole = message_size(N_Q, 64, 64, K)  # one collaborator's version-1 message, for scale
    assert inference.main(["--model_dir", str(model_dir), "--num_workers", "0", "--device", "cpu",
                           "--max_bytes", str(whole // 4), "--tile_size", "16", "--fill", "tiles",
                           "--priority", "features", "--tag", "budget"]) == 0
    summary = json.loads((model_dir / "eval_summary_budget.json").read_text())
    assert summary["link"] == {"coding": "fixed", "num_stages": None, "tile_loss": 0.0, "tile_size": 16, "seed": 0,
                               "max_bytes": whole // 4, "fill": "tiles", "priority": "features", "bundle_bytes": None}
    assert 0 < summary["bytes_per_agent_frame"] <= whole // 4 and summary["packets_lost"] == 0
    assert 0 < summary["arrived_pixel_fraction"] < 0.3  # under a quarter of the bytes, with tile headers
    assert inference.main(["--model_dir", str(model_dir), "--num_workers", "0", "--device", "cpu",
                           "--max_bytes", str(whole // 4), "--tile_size", "16", "--fill", "tiles",
                           "--priority", "features", "--bundle_bytes", "1400", "--tag", "bundled"]) == 0
    bundled = json.loads((model_dir / "eval_summary_bundled.json").read_text())
    assert bundled["link"] == {**summary["link"], "bundle_bytes": 1400}
    assert 0 < bundled["bytes_per_agent_frame"] <= whole // 4 and bundled["packets_sent"] < summary["packets_sent"]
    assert bundled["arrived_pixel_fraction"] >= summary["arrived_pixel_fraction"]  # the headers saved buy tiles
    assert inference.main(["--model_dir", str(model_dir), "--num_workers", "0", "--device", "cpu",
                           "--bundle_bytes", "1400"]) == 2  # bundles need tiles


def test_evaluate_with_the_codec_bypassed(model_dir: Path) -> None:
    from revqom_plugin.errors import UsageError
    from revqom_plugin.opencood import inference

    plain = run(model_dir, tag="coded")
    bypassed = run(model_dir, tag="bypassed", bypass_codec="all")
    assert bypassed["codec_bypassed"] == "all" and "codec_bypassed" not in plain
    assert bypassed["method"] == f"{plain['method']}, codec bypassed"
    messages = run(model_dir, tag="raw_messages", bypass_codec="collaborators")
    assert messages["codec_bypassed"] == "collaborators"
    assert messages["method"] == f"{plain['method']}, collaborators' maps raw"
    assert messages["bytes_per_agent_frame"] == bypassed["bytes_per_agent_frame"]
    # raw float32 is counted for what crosses: 32 * C bits a pixel, a compression ratio of 1
    assert bypassed["bits_per_pixel"] == 32.0 * 256 and bypassed["compression_ratio"] == 1.0
    assert bypassed["bytes_per_agent_frame"] == plain["raw_bytes_per_agent_frame"]
    assert "index_entropy_bits_per_pixel" not in bypassed  # no codes were made
    assert json.loads((model_dir / "eval_summary_bypassed.json").read_text())["codec_bypassed"] == "all"
    with pytest.raises(UsageError, match="bypass_codec must be one of"):
        run(model_dir, bypass_codec="ego")
    with pytest.raises(UsageError, match="no codec to bypass"):  # a raw-feature model
        inference._check_request(None, PLAIN_LINK, 0, "", bypass_codec="all")
    for bad in ({"link": Link(num_stages=1)}, {"table_frames": 1}):
        with pytest.raises(UsageError, match="bypass_codec sends no messages"):
            run(model_dir, bypass_codec="collaborators", **bad)


def test_learned_coding_cli(model_dir: Path, capsys: pytest.CaptureFixture) -> None:
    from revqom_plugin.bitstream import load_context_network
    from revqom_plugin.experiments import learned_coding

    options = ["--train_frames", "2", "--table_frames", "2", "--steps", "3", "--embed_dim", "4", "--hidden_dim", "8",
               "--num_workers", "0"]
    assert learned_coding.main([str(model_dir), *options]) == 0
    summary = json.loads((model_dir / learned_coding.RESULT_FILE).read_text())
    assert summary["lossless"] and summary["maps_coded"] == 2 * 2  # two validation frames, two collaborators each
    rates = summary["rates"]
    assert set(rates) == {"fixed", "order0", "context", "context_matched", "network", "network_stages1",
                          "network_stages2"}
    assert summary["test_dir"].endswith("validate")
    assert rates["fixed"]["bytes_per_map"] == OVERHEAD_BYTES_V2 + 64 * 64 * N_Q * 4 // 8
    assert rates["network_stages1"]["bytes_per_map"] < rates["network_stages2"]["bytes_per_map"] \
        < rates["network"]["bytes_per_map"]
    for rate in rates.values():
        low, high = rate["bits_per_pixel_interval"]
        assert low <= rate["bits_per_pixel"] <= high
    assert len(summary["network"]["ideal_bits_per_pixel_per_stage"]) == N_Q
    assert "| network |" in capsys.readouterr().out
    network, _ = load_context_network(model_dir / learned_coding.CONTEXT_NETWORK_FILE)
    trained = summary["network"]["train_seconds"]
    assert learned_coding.main([str(model_dir), *options]) == 0  # the saved network is reused, not trained again
    again = json.loads((model_dir / learned_coding.RESULT_FILE).read_text())
    assert again["network"]["train_seconds"] == trained and again["rates"] == rates
    assert load_context_network(model_dir / learned_coding.CONTEXT_NETWORK_FILE)[0].digest == network.digest


def test_evaluate_with_network_coded_messages(model_dir: Path) -> None:
    """Real network-coded messages in an evaluation: the bytes ``revqom-learned-coding``
    measured on the same codes, and the detections of fixed-rate messages."""
    from revqom_plugin.bitstream import CodebookMismatchError, load_context_network, save_context_network
    from revqom_plugin.errors import UsageError
    from revqom_plugin.experiments import learned_coding
    from revqom_plugin.opencood import inference

    path = model_dir / learned_coding.CONTEXT_NETWORK_FILE
    if not path.is_file():  # the learned-coding test writes it when it runs first
        assert learned_coding.main([str(model_dir), "--train_frames", "2", "--table_frames", "2", "--steps", "3",
                                    "--embed_dim", "4", "--hidden_dim", "8", "--num_workers", "0"]) == 0
    measured = json.loads((model_dir / learned_coding.RESULT_FILE).read_text())["rates"]["network"]
    assert inference.main(["--model_dir", str(model_dir), "--num_workers", "0", "--device", "cpu",
                           "--coding", "network", "--tag", "network"]) == 0
    network = json.loads((model_dir / "eval_summary_network.json").read_text())
    assert network["context_network"] == str(path) and network["link"]["coding"] == "network"
    assert network["context_network_digest"] == load_context_network(path)[0].digest.hex()
    assert network["bytes_per_agent_frame"] == pytest.approx(measured["bytes_per_map"])
    fixed = run(model_dir, Link(coding="fixed"), tag="fixed_all_stages")
    assert network["bytes_per_agent_frame"] < fixed["bytes_per_agent_frame"]
    for key in AP_KEYS:  # the same codes arrive: the same detections
        assert network[key] == fixed[key] or (math.isnan(network[key]) and math.isnan(fixed[key]))
    bundled = run(model_dir, Link(coding="auto", max_bytes=2000, tile_size=16, bundle_bytes=1400), tag="auto_budget",
                  table_frames=1, context_network=str(path))
    assert 0 < bundled["bytes_per_agent_frame"] <= 2000 and bundled["context_network"] == str(path)
    with pytest.raises(UsageError, match="needs a context network"):
        inference._context_network_path(model_dir.parent, Link(coding="network"), None)
    foreign = model_dir.parent / "foreign_network.safetensors"
    save_context_network(foreign, load_context_network(path)[0], bytes(16))  # fitted on other codebooks
    with pytest.raises(CodebookMismatchError, match="context network"):
        run(model_dir, Link(coding="network"), tag="foreign", context_network=str(foreign))
    with pytest.raises(UsageError, match="needs a ReVQom model"):
        run(model_dir, context_network=str(path), bypass_codec="all")
