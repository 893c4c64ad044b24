"""What the codec adds to a training step: raw CoBEVT against CoBEVT + ReVQom, one process.

Both models are built from the shipped synthetic hypes (``point_pillar_cobevt`` and
``point_pillar_cobevt_revqom_<K>``) with the same seed and trained on the same batches of
``--data``'s training split, loaded once before timing (data loading is the same for both
and is not charged). Steps (forward, loss, backward, optimizer step) alternate between the
two models so that a machine slowing down hits both alike; the table gives the median
seconds per step and the codec's overhead in per cent of the raw step.

    revqom-bench-step --data data/synthetic_zoo [--steps 10] [--k 64] [--device cpu]
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

#: the issue's goal: the codec adds at most this share to a raw training step
OVERHEAD_GOAL = 0.10


def _parse_args(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="revqom-bench-step", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--data", required=True, help="an OPV2V-layout folder with train/ and validate/")
    parser.add_argument("--steps", type=int, default=10, help="timed steps per model (default 10)")
    parser.add_argument("--k", type=int, default=64, choices=[4, 16, 64, 256, 1024], help="codebook size K")
    parser.add_argument("--device", default="", help="cpu, cuda or cuda:N (default: cuda:0 when available)")
    parser.add_argument("--json", type=Path, help="also write the measurements here")
    args = parser.parse_args(argv)
    if args.steps < 1:
        parser.error("--steps must be at least 1")
    return args


class _Trainer:
    """One model with its loss and optimizer, stepping on prepared batches."""

    def __init__(self, stem: str, data: Path, folder: Path, device: Any) -> None:
        import torch
        from opencood.tools import train_utils

        from ..opencood.config import revqom_settings
        from ..opencood.hypes import load_hypes
        from ..opencood.train import build_trainable
        from .runs import prepare_hypes

        path, _ = prepare_hypes(stem, data, folder)
        self.hypes = load_hypes(path)
        torch.manual_seed(0)
        self.model, self.criterion = build_trainable(self.hypes, revqom_settings(self.hypes), device)
        self.model.train()
        self.optimizer = train_utils.setup_optimizer(self.hypes, self.model)

    def step(self, batch: dict) -> float:
        """Seconds of one training step on ``batch``."""
        import torch

        if torch.cuda.is_available():
            torch.cuda.synchronize()
        start = time.perf_counter()
        self.optimizer.zero_grad()
        loss = self.criterion(self.model(batch["ego"]), batch["ego"]["label_dict"])
        loss.backward()
        self.optimizer.step()
        if torch.cuda.is_available():
            torch.cuda.synchronize()
        return time.perf_counter() - start


def _batches(hypes: dict, count: int, device: Any) -> list[dict]:
    """The first ``count`` training batches of ``hypes``' data, on ``device`` (repeated when
    the split has fewer)."""
    from torch.utils.data import DataLoader

    from ..opencood.batch import to_device
    from ..opencood.datasets import build_dataset

    dataset = build_dataset(hypes, visualize=False, train=True)
    loader = DataLoader(dataset, batch_size=hypes["train_params"]["batch_size"], shuffle=False,
                        collate_fn=dataset.collate_batch_train, drop_last=True)
    batches = []
    for batch in loader:
        batches.append(to_device(batch, device))
        if len(batches) == count:
            break
    return [batches[i % len(batches)] for i in range(count)]


def measure(data: Path, steps: int, k: int, device_name: str) -> dict[str, Any]:
    """Median seconds per training step of both models and the codec's overhead (a fraction)."""
    from ..opencood.batch import resolve_device

    device = resolve_device(device_name)
    with tempfile.TemporaryDirectory() as folder:
        raw = _Trainer("point_pillar_cobevt", data, Path(folder), device)
        coded = _Trainer(f"point_pillar_cobevt_revqom_k{k}", data, Path(folder), device)
        batches = _batches(raw.hypes, steps + 1, device)
    raw.step(batches[0]), coded.step(batches[0])  # warm-up: allocator, first-call dispatch
    times: dict[str, list[float]] = {"raw": [], "revqom": []}
    for batch in batches[1:]:
        times["raw"].append(raw.step(batch))
        times["revqom"].append(coded.step(batch))
    raw_s, coded_s = statistics.median(times["raw"]), statistics.median(times["revqom"])
    return {"device": str(device), "K": k, "steps": len(times["raw"]), "batch_size": raw.hypes["train_params"]
            ["batch_size"], "raw_seconds": raw_s, "revqom_seconds": coded_s, "overhead": coded_s / raw_s - 1,
            "goal": OVERHEAD_GOAL, "times": times}


def main(argv: list[str] | None = None) -> int:
    """``revqom-bench-step``; user errors end in one line (exit 2)."""
    from ..cli import run_tool

    return run_tool("revqom-bench-step", _main, argv)


def _main(argv: list[str]) -> int:
    from ..errors import UsageError
    from ..opencood.shims import require_opencood

    args = _parse_args(argv)
    require_opencood()
    if not (Path(args.data) / "train").is_dir():
        raise UsageError(f"{args.data} has no train/ split (revqom-make-data --out {args.data})")
    report = measure(Path(args.data), args.steps, args.k, args.device)
    print(f"\nTraining step, batch {report['batch_size']}, {report['steps']} steps each, {report['device']}:\n")
    print("| model | median s/step | overhead | goal |")
    print("|---|---|---|---|")
    print(f"| CoBEVT, raw features | {report['raw_seconds']:.3f} | - | - |")
    verdict = "met" if report["overhead"] <= OVERHEAD_GOAL else "missed"
    print(f"| CoBEVT + ReVQom (K={args.k}, n_q=3) | {report['revqom_seconds']:.3f} | "
          f"{100 * report['overhead']:+.1f} % | <= {100 * OVERHEAD_GOAL:.0f} % ({verdict}) |")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(report, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
