"""`revqom-demo --quick` end to end: ci data, four models trained and evaluated, results written."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

pytest.importorskip("opencood")

from revqom_plugin.experiments import demo  # noqa: E402


def test_quick_demo_writes_table_plot_and_timings(quick_demo: tuple[Path, Path, dict]) -> None:
    out, data, timings = quick_demo

    text = (out / "results.md").read_text()
    table = text.split("## ")[0]  # the main table (a split-AP table may follow)
    rows = {line.split("|")[1].strip(): [c.strip() for c in line.split("|")[1:-1]]
            for line in table.splitlines() if line.startswith("| ") and not line.startswith("| Method")}
    for label in ("No collaboration (ego only)", "CoBEVT (raw features)", "CoBEVT + ReVQom-S (K=64, n_q=3)",
                  "Where2comm"):
        assert label in rows, table
    summaries = {s["method"]: s for s in json.loads((out / "summaries.json").read_text())}
    raw, rvq = summaries["CoBEVT (raw features)"], summaries["CoBEVT + ReVQom-S (K=64, n_q=3)"]
    hw = raw["raw_bytes_per_agent_frame"] * 8 / (32 * 256)  # pixels of the 256-channel map
    assert hw == 32 * 32
    assert raw["bits_per_pixel"] == 8192 and rvq["K"] == 64
    assert rvq["bytes_per_agent_frame"] == 38 + hw * 18 / 8  # measured serialized message
    assert rows["CoBEVT + ReVQom-S (K=64, n_q=3)"][3] == f"{rvq['bytes_per_agent_frame']:.0f}"
    assert summaries["No collaboration (ego only)"]["bytes_per_agent_frame"] == 0
    where2comm = summaries["Where2comm"]
    assert 0 < where2comm["bytes_per_agent_frame"] <= raw["bytes_per_agent_frame"]
    assert re.search(r"\| 448x \|", table)  # 1048576 / 2342

    assert (out / "rate_accuracy.png").stat().st_size > 1000
    for figure in ("codebook_assignment.png", "bev_detection.png"):
        assert (out / figure).stat().st_size > 1000, figure
    assert set(timings["train_seconds"]) == {"cobevt_raw", "cobevt_revqom_k64", "where2comm", "no_collaboration"}
    assert all(v is not None and v > 0 for v in timings["train_seconds"].values())
    assert timings["total_seconds"] > 0 and timings["quick"] is True
    assert (out / "models" / "cobevt_revqom_k64" / "net_epoch1.pth").is_file()

    # resumable: a second run trains nothing again
    assert demo.main(["--quick", "--out", str(out), "--data", str(data)]) == 0
    again = json.loads((out / "timings.json").read_text())
    assert again["trained_this_run"] == [] and again["train_seconds"] == timings["train_seconds"]
