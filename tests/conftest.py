"""Shared fixtures: deterministic seeds for every test."""

import pytest
import torch


@pytest.fixture(autouse=True)
def _seed() -> None:
    torch.manual_seed(0)


@pytest.fixture(scope="session")
def quick_demo(tmp_path_factory: pytest.TempPathFactory):
    """``revqom-demo --quick`` run once per session: (output dir, data dir, first run's timings)."""
    pytest.importorskip("opencood")
    import json

    from revqom_plugin.opencood import demo

    root = tmp_path_factory.mktemp("quick_demo")
    out, data = root / "demo", root / "data"
    assert demo.main(["--quick", "--out", str(out), "--data", str(data)]) == 0
    return out, data, json.loads((out / "timings.json").read_text())
