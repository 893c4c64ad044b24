"""Shared fixtures: deterministic seeds, a tiny OPV2V-layout data set, one quick demo run."""

from pathlib import Path

import pytest
import torch


@pytest.fixture(autouse=True)
def _seed() -> None:
    torch.manual_seed(0)


@pytest.fixture(scope="session")
def opv2v_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A tiny OPV2V-layout data set (support/opv2v.py): ``train`` (1 scenario, 2 frames, ego
    + 1 CAV) and ``validate`` (1 frame)."""
    pytest.importorskip("opencood")
    from support.opv2v import write_tiny_opv2v

    from revqom_plugin.opencood.shims import apply_compat_shims

    apply_compat_shims()
    root = tmp_path_factory.mktemp("opv2v")
    write_tiny_opv2v(root, "train", scenarios=1, frames=2, cavs=2, seed=1)
    write_tiny_opv2v(root, "validate", scenarios=1, frames=1, cavs=2, seed=2)
    return root


@pytest.fixture(scope="session")
def quick_demo(tmp_path_factory: pytest.TempPathFactory):
    """``revqom-demo --quick`` run once per session: (output dir, data dir, first run's timings)."""
    pytest.importorskip("opencood")
    import json

    from revqom_plugin.experiments import demo

    root = tmp_path_factory.mktemp("quick_demo")
    out, data = root / "demo", root / "data"
    assert demo.main(["--quick", "--out", str(out), "--data", str(data), "--zoo", ""]) == 0  # baselines trained here
    return out, data, json.loads((out / "timings.json").read_text())
