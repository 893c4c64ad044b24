"""Runs an OpenCOOD tool script (train.py, inference.py) through ``revqom-opencood``."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import torch


def run_opencood_tool(script: Path, *args: str, timeout: int = 900) -> None:
    """``python -m revqom_plugin.opencood.launcher SCRIPT ARGS``; fails the test with the output tails."""
    launcher = [sys.executable, "-m", "revqom_plugin.opencood.launcher"]
    run = subprocess.run([*launcher, str(script), *args], capture_output=True, text=True, timeout=timeout)
    assert run.returncode == 0, run.stdout[-2000:] + run.stderr[-4000:]


def train_then_infer(tools: Path, hypes_yaml: Path, model_dir: Path) -> dict:
    """OpenCOOD's own train.py (one epoch) then inference.py on ``model_dir``; its eval.yaml.

    Checks that the trained checkpoint holds codec weights (OpenCOOD's trainer trained the codec).
    """
    from revqom_plugin.opencood.hypes import load_hypes

    run_opencood_tool(tools / "train.py", "--hypes_yaml", str(hypes_yaml), "--model_dir", str(model_dir))
    state = torch.load(model_dir / "net_epoch1.pth", weights_only=True)
    assert any(key.startswith("naive_compressor.codec.") for key in state), "OpenCOOD's trainer trained the codec"
    run_opencood_tool(tools / "inference.py", "--model_dir", str(model_dir), "--fusion_method", "intermediate")
    return load_hypes(model_dir / "eval.yaml")
