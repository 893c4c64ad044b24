"""`revqom-sweep`: the run plan, and a --quick end-to-end run on top of the quick demo."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from revqom_plugin.experiments import sweep
from revqom_plugin.experiments.demo import LABELS


def test_plan_orders_groups_and_shares_the_default_variant() -> None:
    steps = sweep.plan(sweep.GROUPS)
    groups = [group for group, _, _ in steps]
    assert groups[:5] == ["k_sweep"] * 5 and groups[5:8] == ["prefix", "prefix", "tile_loss"]
    assert groups[8:13] == ["ego"] * 5
    # ablations round-robin, the values farthest from the default first
    assert groups[13:21] == ["n_q", "c_rr", "alpha", "recon"] * 2
    assert sorted(groups[13:]) == sorted(["n_q"] * 4 + ["c_rr"] * 5 + ["alpha"] * 3 + ["recon"] * 2)
    first = [variant.options for _, variant, _ in steps[13:17]]
    assert first == [{"num_stages": 1}, {"channel_reduction_ratio": 2}, {"ema_alpha": 0.5}, {"recon_weight": 0.0}]
    names = [variant.name for _, variant, _ in steps]
    default = "revqom_k64_nq3_crr8_a0.8"
    # K=64 in the sweep, both link experiments and one value of each ablation: one model
    assert names.count(default) == 7
    assert len(set(names)) == 5 + 1 + 5 + 3 + 4 + 2 + 1  # K values, dropout model, own-ego K values, ablations
    assert "revqom_k64_nq3_crr8_a0.8_qd0.5" in names
    assert [names[i] for i in (8, 10)] == ["revqom_k4_nq3_crr8_a0.8_ego", "revqom_k64_nq3_crr8_a0.8_ego"]
    assert all(v.block["keep_ego_features"] for _, v, _ in steps[8:13])
    assert {e.tag for e in steps[0][2]} == {"", "entropy"}
    assert {e.tag for e in steps[2][2]} == {"", "entropy", "context"}  # context model at K=64 only
    assert [e.tile_loss for e in steps[7][2]] == [0.0, 0.1, 0.3, 0.5]
    assert [e.num_stages for e in steps[5][2]] == [None, 1, 2]


def test_variant_starts_from_the_shipped_file_of_its_k() -> None:
    assert sweep.Variant({"codebook_size": 1024}).stem == "point_pillar_cobevt_revqom_k1024"
    assert sweep.Variant({"num_stages": 1}).stem == "point_pillar_cobevt_revqom_k64"
    assert sweep.Variant({"ema_alpha": 0.99}).name == "revqom_k64_nq3_crr8_a0.99"
    assert sweep.Variant({"recon_weight": 0.0}).name == "revqom_k64_nq3_crr8_a0.8_rw0.0"
    assert sweep.Variant({"recon_weight": 0.0}).block["recon_weight"] == 0.0


def test_unknown_group_is_refused() -> None:
    with pytest.raises(SystemExit):
        sweep.parse_args(["--groups", "k_sweep,bogus"])


def test_quick_sweep_link_and_alpha(quick_demo: tuple[Path, Path, dict], tmp_path: Path) -> None:
    demo_out, data, _ = quick_demo
    out = tmp_path / "sweep"
    argv = ["--quick", "--out", str(out), "--demo", str(demo_out), "--data", str(data), "--groups", "link,alpha"]
    assert sweep.main(argv) == 0

    results = json.loads((out / "summaries.json").read_text())
    variants = results["variants"]
    by = {(r["variant"], r["evaluation"]): r for r in variants}
    default = "revqom_k64_nq3_crr8_a0.8"
    # the demo's ReVQom-S is reused, not trained again
    assert by[(default, "plain")]["model_dir"] == str(demo_out / "models" / "cobevt_revqom_k64")
    assert not (out / "models" / default).exists()
    for name in ("revqom_k64_nq3_crr8_a0.8_qd0.5", "revqom_k64_nq3_crr8_a0.5", "revqom_k64_nq3_crr8_a0.99"):
        assert (out / "models" / name / "net_epoch1.pth").is_file(), name
    dropout_config = (out / "models" / "revqom_k64_nq3_crr8_a0.8_qd0.5" / "config.yaml").read_text()
    assert "quantizer_dropout: 0.5" in dropout_config

    # stage prefixes cost fewer bytes; tile loss loses packets and never crashes
    full = by[(default, "plain")]["bytes_per_agent_frame"]
    one, two = by[(default, "prefix1")]["bytes_per_agent_frame"], by[(default, "prefix2")]["bytes_per_agent_frame"]
    assert one < two < full
    assert by[(default, "loss0")]["packets_lost"] == 0
    assert by[(default, "loss50")]["packets_lost"] > 0
    for key in ("ap30", "ap50", "ap70"):
        assert all(0.0 <= r[key] <= 1.0 for r in variants if r[key] == r[key])  # NaN allowed: no detections

    report = (out / "sweep.md").read_text()
    assert "## Ablations" in report and "## Stage prefixes and tile loss" in report
    assert "| alpha | 0.99 |" in report and "| alpha | 0.5 |" in report
    assert "## Reference models" in report, report
    assert f"| {LABELS['no_collaboration']} |" in report and f"| {LABELS['cobevt_raw']} |" in report
    for figure in ("ablations.png", "link.png"):
        assert (out / figure).stat().st_size > 1000, figure

    # resumable: a second run trains and evaluates nothing again
    checkpoint = out / "models" / "revqom_k64_nq3_crr8_a0.5" / "net_epoch1.pth"
    summary = out / "models" / "revqom_k64_nq3_crr8_a0.5" / "eval_summary.json"
    stamps = checkpoint.stat().st_mtime_ns, summary.stat().st_mtime_ns
    assert sweep.main(argv) == 0
    assert (checkpoint.stat().st_mtime_ns, summary.stat().st_mtime_ns) == stamps

    # --report_only: the same report from the summaries; a group never run adds only
    # what is already evaluated (here the demo's K=64), nothing is trained or evaluated
    (out / "sweep.md").unlink()
    assert sweep.main([*argv, "--report_only"]) == 0
    assert (out / "sweep.md").read_text() == report
    assert sweep.main([*argv[:-1], "k_sweep,link,alpha", "--report_only"]) == 0
    assert "## K sweep" in (out / "sweep.md").read_text()
    assert not (out / "models" / "revqom_k4_nq3_crr8_a0.8").exists()
    assert (checkpoint.stat().st_mtime_ns, summary.stat().st_mtime_ns) == stamps


def test_k_sweep_table_puts_coded_sizes_beside_the_entropy() -> None:
    base = {"group": "k_sweep", "variant": "revqom_k4_nq3_crr8_a0.8", "K": 4, "options": {}}
    plain = {**base, "evaluation": "plain", "nominal_bits_per_pixel": 6.0, "bytes_per_agent_frame": 806.0,
             "bits_per_pixel": 6.297, "index_entropy_bits_per_pixel": 2.917, "ap30": 0.1, "ap50": 0.05, "ap70": 0.0}
    coded_bytes = 54 + 384  # version-2 header and CRC + payload
    entropy = {**base, "evaluation": "entropy", "bytes_per_agent_frame": float(coded_bytes),
               "bits_per_pixel": coded_bytes * 8 / 1024, "table_entropy_bits_per_pixel": 2.96,
               "encode_ms_per_message": 2.0, "decode_ms_per_message": 1.5}
    (row,) = [line for line in sweep.k_sweep_table([plain, entropy]).splitlines() if line.startswith("| 4 |")]
    cells = [c.strip() for c in row.split("|")[1:-1]]
    assert cells[:4] == ["4", "6", "806", "438"]
    assert cells[6] == "3.00" and cells[7] == "2.96" and cells[8] == f"{3.0 / 2.96:.3f}"  # payload vs table
    assert cells[10] == f"{806 / 438:.1f}" and cells[15] == "3.5"


def test_own_ego_table_compares_with_the_k_sweep() -> None:
    common = {"evaluation": "plain", "K": 4, "bytes_per_agent_frame": 806.0, "ap30": 0.2, "ap70": 0.01}
    reconstructed = {**common, "group": "k_sweep", "variant": "revqom_k4_nq3_crr8_a0.8", "ap50": 0.013}
    own = {**common, "group": "ego", "variant": "revqom_k4_nq3_crr8_a0.8_ego", "ap50": 0.075,
           "ap50_ego_visible": 0.09, "train_seconds": 150.0}
    alone = {**own, "K": 16, "variant": "revqom_k16_nq3_crr8_a0.8_ego"}  # no K sweep row for it
    table = sweep.own_ego_table([reconstructed, own, alone]).splitlines()
    cells = [[c.strip() for c in line.split("|")[1:-1]] for line in table[2:]]
    assert cells[0] == ["4", "806", "0.200", "0.075", "0.010", "0.013", "+0.062", "0.090", "150"]
    assert cells[1][5:7] == ["-", "-"] and len(cells) == 2
