"""`revqom-demo --quick` end to end: ci data, the baselines (the zoo's, or trained here), ReVQom-S
fine-tuned from the raw model, every model evaluated, results written; resumable."""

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
    assert set(demo.LABELS.values()) <= set(rows), table
    summaries = {s["method"]: s for s in json.loads((out / "summaries.json").read_text())}
    raw, rvq = summaries[demo.LABELS["cobevt_raw"]], summaries[demo.LABELS["cobevt_revqom_k64"]]
    hw = raw["raw_bytes_per_agent_frame"] * 8 / (32 * 128)  # pixels of the 128-channel map
    assert hw == 64 * 64
    assert raw["bits_per_pixel"] == 4096 and rvq["K"] == 64
    assert rvq["bytes_per_agent_frame"] == 38 + hw * 18 / 8  # measured serialized message
    assert rows[demo.LABELS["cobevt_revqom_k64"]][3] == f"{rvq['bytes_per_agent_frame']:.0f}"
    assert re.search(r"\| 227x \|", table)  # 2097152 / 9254
    assert summaries[demo.LABELS["no_collaboration"]]["bytes_per_agent_frame"] == 0
    autoencoder = summaries[demo.LABELS["autoencoder_c32"]]
    assert autoencoder["bytes_per_agent_frame"] == hw * 4 * 4 and autoencoder["compression_ratio"] == 32
    where2comm = summaries[demo.LABELS["where2comm"]]
    assert 0 < where2comm["bytes_per_agent_frame"] <= raw["bytes_per_agent_frame"]
    assert where2comm["comm_thre"] == 0.01
    assert all(len(s["ap50_ci95"]) == 2 for s in summaries.values())

    assert (out / "rate_accuracy.png").stat().st_size > 1000
    for figure in ("codebook_assignment.png", "bev_detection.png"):
        assert (out / figure).stat().st_size > 1000, figure
    assert timings["steps"] == 2 and timings["quick"] is True and timings["total_seconds"] > 0
    assert timings["baselines"].startswith(("from the zoo", "trained here"))
    assert "cobevt_revqom_k64" in timings["train_seconds"]
    assert (out / "models" / "cobevt_revqom_k64" / "net_epoch1.pth").is_file()

    # resumable: a second run trains nothing again
    assert demo.main(["--quick", "--out", str(out), "--data", str(data), "--zoo", ""]) == 0  # baselines trained here
    again = json.loads((out / "timings.json").read_text())
    assert again["train_seconds"] == {}


def test_baselines_come_from_the_zoo_as_far_as_it_has_them(tmp_path: Path) -> None:
    zoo, out = tmp_path / "zoo", tmp_path / "out"
    for name in (demo.FINE_TUNE_BASE, "where2comm"):
        (zoo / name).mkdir(parents=True)
        (zoo / name / "config.yaml").write_text("name: x\n")
        (zoo / name / "net_epoch1.pth").write_bytes(b"weights")
    found = demo.baseline_dirs(zoo, out)
    assert found == {"cobevt_raw": out / "models" / "cobevt_raw", "where2comm": out / "models" / "where2comm"}
    assert (out / "models" / "where2comm" / "net_epoch1.pth").read_bytes() == b"weights"
    assert demo.baseline_dirs(None, out) is None
    (zoo / demo.FINE_TUNE_BASE / "net_epoch1.pth").unlink()  # without the base every baseline is trained here
    assert demo.baseline_dirs(zoo, tmp_path / "other") is None
