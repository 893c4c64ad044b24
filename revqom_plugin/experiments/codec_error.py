"""`revqom-codec-error`: where a ReVQom model's reconstruction error sits on the BEV map.

    revqom-codec-error runs/zoo/cobevt_revqom_k64_long --dataset_dir data/synthetic_zoo/test
    revqom-codec-error MODEL_DIR --max_frames 30 --out results/codec_error.md

Runs the model over the first frames of a split (batch 1, the wire in the loop as in
``revqom-infer``) and splits every map the codec slot sees into pixel regions: the BEV
bounding rectangle of each ground-truth car, labelled with its visibility subset
(``ego_visible`` / ``collab_only`` / ``unseen``, docs/opencood.md; ``car`` for data
without hit counts), and ``background`` (every other pixel). For the ego's row and for the
collaborators' rows apart it prints, per region, the pixels counted, the relative error
``sum ||F_hat - F||^2 / sum ||F||^2`` over them and the feature energy ``sum ||F||^2`` per
pixel, where F is the map entering the codec and F_hat what the receiver restores.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ..cli import run_tool
from ..errors import UsageError
from ..opencood.batch import resolve_device
from ..opencood.config import revqom_settings
from ..opencood.inference import load_trained_model, model_hypes
from ..opencood.slots import codec_slots
from .regions import labelled_frames, parse_probe_args, pixel_regions, print_and_write_tables, probe_parser

@dataclass
class RegionError:
    """Sums over the pixels of one (row role, region) pair."""
    pixels: int = 0
    error: float = 0.0  # sum ||F_hat - F||^2
    energy: float = 0.0  # sum ||F||^2

    def row(self, role: str, region: str) -> dict[str, Any]:
        return {"rows": role, "region": region, "pixels": self.pixels,
                "relative_error": self.error / self.energy if self.energy > 0 else float("nan"),
                "energy_per_pixel": self.energy / self.pixels if self.pixels else float("nan")}


class RegionErrorTally:
    """Relative reconstruction error per row role (``ego``: row 0 of a one-sample batch,
    OpenCOOD's ego; ``collaborators``: the other rows) and pixel region."""

    def __init__(self) -> None:
        self.sums: dict[tuple[str, str], RegionError] = {}

    def add(self, features: torch.Tensor, restored: torch.Tensor, regions: np.ndarray) -> None:
        """One frame: ``features`` and ``restored`` (agents, C, H, W), ``regions`` (H, W)."""
        if features.shape != restored.shape or features.shape[-2:] != regions.shape:
            raise ValueError(f"shapes differ: features {tuple(features.shape)}, restored {tuple(restored.shape)}, "
                             f"regions {regions.shape}")
        error = (restored.float() - features.float()).square().sum(1).cpu().numpy()
        energy = features.float().square().sum(1).cpu().numpy()
        for name in np.unique(regions):
            mask = regions == name
            for role, rows in (("ego", slice(0, 1)), ("collaborators", slice(1, None))):
                if not error[rows].size:
                    continue
                entry = self.sums.setdefault((role, str(name)), RegionError())
                entry.pixels += int(mask.sum()) * error[rows].shape[0]
                entry.error += float(error[rows][:, mask].sum())
                entry.energy += float(energy[rows][:, mask].sum())

    def rows(self) -> list[dict[str, Any]]:
        return [entry.row(role, region) for (role, region), entry in sorted(self.sums.items())]


def codec_error_by_region(model_dir: str | Path, dataset_dir: str | None = None, max_frames: int = 30,
                          device_name: str = "") -> list[dict[str, Any]]:
    """The table rows of :class:`RegionErrorTally` over the first ``max_frames`` frames of
    ``dataset_dir`` (default: the config's ``validate_dir``) for the model of ``model_dir``
    (its latest checkpoint, loaded strictly)."""
    model_path = Path(model_dir)
    if revqom_settings(model_hypes(model_path)) is None:
        raise UsageError(f"{model_path} is not a ReVQom model (compression: revqom): no codec to measure")
    device = resolve_device(device_name)
    hypes, _, model = load_trained_model(model_path, dataset_dir, device)
    slot = codec_slots(model)[0]
    captured: dict[str, torch.Tensor] = {}
    hook = slot.register_forward_hook(lambda module, args, output: captured.update(features=args[0], restored=output))
    lidar_range = hypes["preprocess"]["cav_lidar_range"]
    tally = RegionErrorTally()
    try:
        for corners, labels in labelled_frames(model, hypes, max_frames, device, "codec error"):
            features = captured["features"]
            tally.add(features, captured["restored"], pixel_regions(corners, labels, lidar_range,
                                                                    tuple(features.shape[-2:])))
    finally:
        hook.remove()
    return tally.rows()


def format_table(rows: list[dict[str, Any]], title: str) -> str:
    """A markdown table of :func:`codec_error_by_region`'s rows."""
    lines = [f"### {title}", "", "| rows | region | pixels | relative error | energy per pixel |", "|---|---|---|---|---|"]
    lines += [f"| {r['rows']} | {r['region']} | {r['pixels']} | {r['relative_error']:.3f} | {r['energy_per_pixel']:.1f} |"
              for r in rows]
    return "\n".join(lines) + "\n"


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    return parse_probe_args(probe_parser("revqom-codec-error", __doc__.split("\n")[0], "ReVQom"), argv)


def _main(argv: list[str]) -> int:
    args = parse_args(argv)
    return print_and_write_tables(args, lambda model_dir: format_table(
        codec_error_by_region(model_dir, args.dataset_dir, args.max_frames, args.device),
        f"{Path(model_dir).name} ({args.max_frames} frames at most)"))


def main(argv: list[str] | None = None) -> int:
    return run_tool("revqom-codec-error", _main, argv)


if __name__ == "__main__":
    sys.exit(main())
