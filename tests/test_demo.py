"""`revqom-demo --quick` end to end: ci data, the baselines (the zoo's, or trained here), ReVQom-S
fine-tuned from the raw model, the zoo's longer trainings, every row evaluated, results written;
resumable."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

pytest.importorskip("opencood")

from revqom_plugin.experiments import demo  # noqa: E402

REPOSITORY_ZOO = Path(__file__).resolve().parents[1] / "zoo"


def _main_table(out: Path) -> dict[str, list[str]]:
    """Row label -> cells of ``out/results.md``'s main table (a split-AP table may follow)."""
    table = (out / "results.md").read_text().split("## ")[0]
    return {line.split("|")[1].strip(): [c.strip() for c in line.split("|")[1:-1]]
            for line in table.splitlines() if line.startswith("| ") and not line.startswith("| Method")}


def test_quick_demo_writes_table_plot_and_timings(quick_demo: tuple[Path, Path, dict]) -> None:
    out, data, timings = quick_demo

    text = (out / "results.md").read_text()
    table = text.split("## ")[0]
    rows = _main_table(out)
    assert set(rows) == {demo.LABELS[name] for name in (*demo.BASELINES, "cobevt_revqom_k64")}, table
    # without a zoo its longer trainings are left out, and said so
    assert all(demo.LABELS[row] in text.split("left out:")[1] for row in demo.ZOO_ROWS), text
    summaries = {s["method"]: s for s in json.loads((out / "summaries.json").read_text())}
    raw, rvq = summaries[demo.LABELS["cobevt_raw"]], summaries[demo.LABELS["cobevt_revqom_k64"]]
    hw = raw["raw_bytes_per_agent_frame"] * 8 / (32 * 128)  # pixels of the 128-channel map
    assert hw == 64 * 64
    assert raw["bits_per_pixel"] == 4096 and rvq["K"] == 64
    assert rvq["bytes_per_agent_frame"] == 38 + hw * 18 / 8  # measured serialized message
    assert rows[demo.LABELS["cobevt_revqom_k64"]][3] == f"{rvq['bytes_per_agent_frame']:.0f}"
    assert re.search(r"\| 227x \|", table)  # 2097152 / 9254
    assert summaries[demo.LABELS["no_collaboration"]]["bytes_per_agent_frame"] == 0
    assert all(len(s["ap50_ci95"]) == 2 for s in summaries.values())

    assert (out / "rate_accuracy.png").stat().st_size > 1000
    for figure in ("codebook_assignment.png", "bev_detection.png"):
        assert (out / figure).stat().st_size > 1000, figure
    assert timings["steps"] == 2 and timings["quick"] is True and timings["total_seconds"] > 0
    assert timings["baselines"] == "trained here"
    assert "cobevt_revqom_k64" in timings["train_seconds"]
    assert (out / "models" / "cobevt_revqom_k64" / "net_epoch1.pth").is_file()

    # resumable: a second run trains nothing again
    assert demo.main(["--quick", "--out", str(out), "--data", str(data), "--zoo", ""]) == 0  # baselines trained here
    again = json.loads((out / "timings.json").read_text())
    assert again["train_seconds"] == {}


def test_baselines_come_from_the_zoo_as_far_as_it_has_them(tmp_path: Path) -> None:
    zoo, out = tmp_path / "zoo", tmp_path / "out"
    for name in (demo.FINE_TUNE_BASE, "no_collaboration"):
        (zoo / name).mkdir(parents=True)
        (zoo / name / "config.yaml").write_text("name: x\n")
        (zoo / name / "net_epoch1.pth").write_bytes(b"weights")
    found = demo.baseline_dirs(zoo, out)
    assert found == {"cobevt_raw": out / "models" / "cobevt_raw",
                     "no_collaboration": out / "models" / "no_collaboration"}
    assert (out / "models" / "no_collaboration" / "net_epoch1.pth").read_bytes() == b"weights"
    assert demo.zoo_row_dirs(zoo, out) == {}  # none of the longer trainings
    assert demo.baseline_dirs(None, out) is None
    (zoo / demo.FINE_TUNE_BASE / "net_epoch1.pth").unlink()  # without the base every baseline is trained here
    assert demo.baseline_dirs(zoo, tmp_path / "other") is None


def test_quick_demo_with_the_zoo_evaluates_its_longer_trainings_as_the_zoo_does(
        quick_demo: tuple[Path, Path, dict], tmp_path: Path) -> None:
    _, data, _ = quick_demo
    out = tmp_path / "demo"
    assert demo.main(["--quick", "--out", str(out), "--data", str(data), "--zoo", str(REPOSITORY_ZOO)]) == 0
    timings = json.loads((out / "timings.json").read_text())
    assert timings["baselines"] == f"from {REPOSITORY_ZOO}" and timings["left_out"] == []
    assert set(timings["train_seconds"]) == {"cobevt_revqom_k64"}  # the baselines are the zoo's
    assert set(_main_table(out)) == set(demo.LABELS.values())
    summaries = {s["method"]: s for s in json.loads((out / "summaries.json").read_text())}
    raw = summaries[demo.LABELS["control_long"]]["raw_bytes_per_agent_frame"]
    pixels = raw * 8 / (32 * 128)
    for threshold in demo.WHERE2COMM_THRESHOLDS:
        where2comm = summaries[demo.LABELS[demo.where2comm_row(threshold)]]
        assert where2comm["comm_thre"] == threshold and 0 <= where2comm["bytes_per_agent_frame"] <= raw
    autoencoder = summaries[demo.LABELS["autoencoder_c16_long"]]
    assert autoencoder["bytes_per_agent_frame"] == pixels * 128 / 16 * 4 and autoencoder["compression_ratio"] == 16
    whole, budget = summaries[demo.LABELS["best_codec"]], summaries[demo.LABELS["best_codec_budget"]]
    assert whole["bytes_per_agent_frame"] == 38 + pixels * 18 / 8
    assert 0 < budget["bytes_per_agent_frame"] <= demo.BEST_CODEC_BUDGET
    model, evaluation = demo.ZOO_ROWS["best_codec_budget"]
    published = json.loads((REPOSITORY_ZOO / model / f"eval_summary_{evaluation.tag}.json").read_text())
    assert budget["context_network_digest"] == published["context_network_digest"]  # the zoo's own network
    assert summaries[demo.LABELS["no_collaboration_long"]]["bytes_per_agent_frame"] == 0
    # the plot joins only the rows of one model's curve: every other row is a point of its own
    families = [s["family"] for s in summaries.values()]
    assert {f for f in families if families.count(f) > 1} == set(demo.CURVES.values())
