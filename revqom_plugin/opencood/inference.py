"""`revqom-infer`: AP@0.3/0.5/0.7 and measured communication of a trained model dir.

    revqom-infer --model_dir DIR [--epoch N] [--max_frames N] [--dataset_dir DIR]

Writes ``DIR/eval.yaml`` and ``DIR/eval_summary.json`` and prints a one-line table.
AP is OpenCOOD's matching with detections sorted globally by score (``ap30`` ...);
OpenCOOD's frame-ordered variant is alongside (``ap30_per_frame`` ...). On data whose
yamls carry ``num_lidar_hits_per_agent`` (the synthetic data) AP is also split into
objects the ego sees and objects only collaborators see (``ap30_ego_visible``,
``ap30_collab_only`` ..., ``num_gt_ego_visible``, ``num_gt_collab_only``; see
:mod:`.visibility` and :class:`.metrics.SplitDetectionStats`).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path
from typing import Any

import torch
from torch.utils.data import DataLoader
from tqdm import tqdm

from .bandwidth import BandwidthMeter
from .builder import build_model
from .checkpoint import load_strict, resolve_checkpoint
from .compat import apply_compat_shims
from .config import settings_from_hypes, uses_revqom
from .datasets import build_dataset
from .hypes import load_hypes, save_hypes
from .metrics import DetectionStats, SplitDetectionStats
from .slots import measuring_slots
from .train import to_device
from .visibility import frame_visibility_labels


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--model_dir", required=True, help="a dir written by revqom-train (config.yaml + net_epochN.pth)")
    parser.add_argument("--epoch", type=int, help="checkpoint epoch (default: the latest)")
    parser.add_argument("--dataset_dir", help="evaluate on this split instead of the config's validate_dir")
    parser.add_argument("--max_frames", type=int, help="evaluate only the first N frames")
    parser.add_argument("--num_workers", type=int, default=2)
    parser.add_argument("--device", default="", help="cpu or cuda (default: cuda when available)")
    return parser.parse_args(argv)


def method_description(hypes: dict) -> dict[str, Any]:
    """Method name, K, n_q and nominal bits per pixel of a hypes dict."""
    fusion = hypes.get("fusion", {}).get("core_method", "")
    core = hypes["model"]["core_method"]
    if uses_revqom(hypes):
        settings = settings_from_hypes(hypes)
        return {
            "method": f"{core} + ReVQom (K={settings.codebook_size}, n_q={settings.num_stages})",
            "codec": "revqom",
            "K": settings.codebook_size,
            "n_q": settings.num_stages,
            "nominal_bits_per_pixel": settings.num_stages * math.log2(settings.codebook_size),
        }
    if "where2comm" in core:
        codec = "where2comm"
    elif "intermediate" in fusion.lower():
        codec = "raw"
    else:
        codec = fusion.lower().replace("fusiondataset", "") or "none"
    return {"method": core if codec == "raw" else f"{core} ({codec})", "codec": codec, "K": None, "n_q": None}


class _CommunicationRate:
    """Forward hook keeping the ``com`` rate and ``comm_masks`` a (Where2comm) model reports."""

    def __init__(self) -> None:
        self.rate: float | None = None
        self.masks: torch.Tensor | None = None

    def __call__(self, module: torch.nn.Module, inputs: tuple, output: dict) -> None:
        if isinstance(output, dict):
            self.rate = float(output["com"]) if "com" in output else None
            self.masks = output.get("comm_masks")

    def pop(self) -> dict[str, Any]:
        found = {"selected_fraction": self.rate, "selection_masks": self.masks}
        self.rate, self.masks = None, None
        return found


def _inference_fn(hypes: dict):
    from opencood.tools import inference_utils

    fusion = hypes["fusion"]["core_method"].lower()
    if "late" in fusion:
        return inference_utils.inference_late_fusion
    if "early" in fusion:
        return inference_utils.inference_early_fusion
    return inference_utils.inference_intermediate_fusion


def evaluate(model_dir: str, epoch: int | None = None, dataset_dir: str | None = None,
             max_frames: int | None = None, num_workers: int = 2, device_name: str = "") -> dict[str, Any]:
    """Run inference over a split; returns the summary written to ``eval_summary.json``."""
    apply_compat_shims()

    model_path = Path(model_dir)
    hypes = load_hypes(model_path / "config.yaml")
    if dataset_dir:
        hypes["validate_dir"] = dataset_dir
    device = torch.device("cuda" if torch.cuda.is_available() and device_name != "cpu" else "cpu")
    checkpoint = resolve_checkpoint(str(model_path / f"net_epoch{epoch}.pth") if epoch else str(model_path))
    model = build_model(hypes, probe_raw=True)
    load_strict(model, checkpoint)
    model.to(device).eval()

    dataset = build_dataset(hypes, visualize=False, train=False)
    loader = DataLoader(dataset, batch_size=1, shuffle=False, num_workers=num_workers,
                        collate_fn=dataset.collate_batch_test)
    infer = _inference_fn(hypes)
    description = method_description(hypes)
    communication = _CommunicationRate()
    model.register_forward_hook(communication)
    stats, meter = DetectionStats(), BandwidthMeter()
    split: SplitDetectionStats | None = SplitDetectionStats()
    total = len(loader) if max_frames is None else min(max_frames, len(loader))
    start = time.perf_counter()
    with torch.no_grad():
        for i, batch in enumerate(tqdm(loader, total=total, desc="inference", leave=False)):
            if i >= total:
                break
            batch = to_device(batch, device)
            pred_box, pred_score, gt_box = infer(batch, model, dataset)
            stats.add_frame(pred_box, pred_score, gt_box)
            if split is not None:
                labels = frame_visibility_labels(dataset, i, batch, gt_box)
                if labels is None:
                    split = None  # the data carries no hit counts (not the synthetic data)
                else:
                    split.add_frame(pred_box, pred_score, gt_box, labels)
            records = [slot.last for slot in measuring_slots(model) if slot.last is not None]
            meter.add_frame(records, ego_rows=(0,), **communication.pop())
    seconds = time.perf_counter() - start
    summary: dict[str, Any] = {**description, **stats.summary(), **meter.summary()}
    if split is not None and split.num_frames:
        summary.update(split.summary())
    summary.update(num_frames=stats.num_frames, checkpoint=Path(checkpoint).name,
                   seconds_per_frame=seconds / max(1, stats.num_frames), dataset=hypes["validate_dir"])
    if description["codec"] in {"none", "late"}:
        summary.update(bits_per_pixel=0.0, bytes_per_agent_frame=0.0, compression_ratio=None)
    save_hypes(summary, model_path / "eval.yaml")
    (model_path / "eval_summary.json").write_text(json.dumps(summary, indent=2, allow_nan=True))
    return summary


def format_row(summary: dict[str, Any]) -> str:
    ratio = summary.get("compression_ratio")
    ratio_text = "-" if ratio is None else f"{ratio:.0f}x"
    return (
        f"| {summary['method']} | {summary['bits_per_pixel']:.2f} | {summary['bytes_per_agent_frame']:.0f} | "
        f"{summary['ap30']:.3f} | {summary['ap50']:.3f} | {summary['ap70']:.3f} | {ratio_text} | "
        f"{summary['num_frames']} |"
    )


TABLE_HEADER = (
    "| method | bpp | bytes/agent/frame | AP@0.3 | AP@0.5 | AP@0.7 | compression | frames |\n"
    "|---|---|---|---|---|---|---|---|"
)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    summary = evaluate(args.model_dir, args.epoch, args.dataset_dir, args.max_frames, args.num_workers, args.device)
    print(TABLE_HEADER)
    print(format_row(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
