"""`revqom-fusion-weights`: where a Where2comm model's fusion takes its evidence from.

    revqom-fusion-weights runs/zoo/where2comm_long --dataset_dir data/synthetic_zoo/test --comm_thre 0.03
    revqom-fusion-weights MODEL_DIR --max_frames 30 --out results/fusion_weights.md

Where2comm fuses a frame's maps with a parameter-free attention: at every pixel the ego's
feature vector is the query, each agent's map (ego first; a collaborator's unselected pixels
are zero vectors) a key and value, and the fused vector is the softmax-weighted sum
(:meth:`~revqom_plugin.fusion.where2comm_attn.AttentionFusion.weights`). Over the first frames
of a split this tool splits every fused map into the ground-truth car regions of
:mod:`.regions` and prints, per region, the mean weight the ego's query puts on its own map,
on the collaborators' sent pixels and on their unsent (zero) ones, the share of pixels where
one collaborator takes more than half, and the mean feature norms of the ego's map and of the
collaborators' sent pixels.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ..cli import run_tool
from ..errors import UsageError
from ..fusion.where2comm_attn import AttentionFusion
from ..opencood.batch import resolve_device
from ..opencood.inference import load_trained_model
from .regions import labelled_frames, parse_probe_args, pixel_regions, print_and_write_tables, probe_parser


@dataclass
class RegionWeights:
    """Sums over the pixels of one region."""

    pixels: int = 0
    ego_weight: float = 0.0  # the ego query's weight on the ego's own map
    sent_weight: float = 0.0  # ... on the collaborators' sent (non-zero) pixels
    unsent_weight: float = 0.0  # ... on their unsent (all-zero) pixels
    collaborator_majority: int = 0  # pixels where one collaborator's weight is > 0.5
    ego_norm: float = 0.0  # sum of ||x_ego||
    sent_norm: float = 0.0  # sum of ||x_l|| over the collaborators' sent pixels
    sent_pixels: int = 0  # collaborator pixels sent

    def row(self, region: str) -> dict[str, Any]:
        share = (lambda value: value / self.pixels if self.pixels else float("nan"))  # noqa: E731
        return {"region": region, "pixels": self.pixels, "ego_weight": share(self.ego_weight),
                "sent_weight": share(self.sent_weight), "unsent_weight": share(self.unsent_weight),
                "collaborator_majority": share(self.collaborator_majority), "ego_norm": share(self.ego_norm),
                "sent_norm": self.sent_norm / self.sent_pixels if self.sent_pixels else float("nan")}


class FusionWeightTally:
    """The attention weights of the ego's query per pixel region, summed over frames."""

    def __init__(self) -> None:
        self.sums: dict[str, RegionWeights] = {}

    def add(self, maps: torch.Tensor, weights: torch.Tensor, regions: np.ndarray) -> None:
        """One fusion: ``maps`` [L, C, H, W] (ego first, as fused), ``weights`` [L, 1, H, W]
        (:meth:`AttentionFusion.weights` of ``maps``), ``regions`` (H, W)."""
        if weights.shape != (maps.shape[0], 1, *maps.shape[-2:]) or maps.shape[-2:] != regions.shape:
            raise ValueError(f"shapes differ: maps {tuple(maps.shape)}, weights {tuple(weights.shape)}, "
                             f"regions {regions.shape}")
        weight = weights[:, 0].float().cpu().numpy()  # [L, H, W]
        norm = maps.float().norm(dim=1).cpu().numpy()
        sent = (maps.abs().amax(dim=1) > 0).cpu().numpy()
        majority = (weight[1:] > 0.5).any(axis=0) if len(weight) > 1 else np.zeros(regions.shape, dtype=bool)
        for name in np.unique(regions):
            mask = regions == name
            entry = self.sums.setdefault(str(name), RegionWeights())
            collaborators_sent, collaborators_weight = sent[1:][:, mask], weight[1:][:, mask]
            entry.pixels += int(mask.sum())
            entry.ego_weight += float(weight[0][mask].sum())
            entry.sent_weight += float(collaborators_weight[collaborators_sent].sum())
            entry.unsent_weight += float(collaborators_weight[~collaborators_sent].sum())
            entry.collaborator_majority += int(majority[mask].sum())
            entry.ego_norm += float(norm[0][mask].sum())
            entry.sent_norm += float(norm[1:][:, mask][collaborators_sent].sum())
            entry.sent_pixels += int(collaborators_sent.sum())

    def rows(self) -> list[dict[str, Any]]:
        return [entry.row(region) for region, entry in sorted(self.sums.items())]


def fusion_weights_by_region(model_dir: str | Path, dataset_dir: str | None = None, max_frames: int = 30,
                             device_name: str = "", comm_thre: float | None = None) -> list[dict[str, Any]]:
    """The table rows of :class:`FusionWeightTally` over the first ``max_frames`` frames of
    ``dataset_dir`` (default: the config's ``validate_dir``) for the Where2comm model of
    ``model_dir`` (latest checkpoint, loaded strictly; ``comm_thre``: its threshold, default
    the config's), every fusion level together."""
    device = resolve_device(device_name)
    hypes, _, model = load_trained_model(Path(model_dir), dataset_dir, device, comm_thre)
    fusions = [module for module in model.modules() if isinstance(module, AttentionFusion)]
    if not fusions:
        raise UsageError(f"{model_dir} is not a Where2comm model: it has no attention fusion to measure")
    lidar_range = hypes["preprocess"]["cav_lidar_range"]
    tally = FusionWeightTally()
    seen: list[tuple[AttentionFusion, torch.Tensor]] = []
    hooks = [fusion.register_forward_hook(lambda module, args, output: seen.append((module, args[0])))
             for fusion in fusions]
    try:
        for corners, labels in labelled_frames(model, hypes, max_frames, device, "fusion weights"):
            for module, maps in seen:
                regions = pixel_regions(corners, labels, lidar_range, tuple(maps.shape[-2:]))
                tally.add(maps, module.weights(maps), regions)
            seen.clear()
    finally:
        for hook in hooks:
            hook.remove()
    return tally.rows()


def format_table(rows: list[dict[str, Any]], title: str) -> str:
    """A markdown table of :func:`fusion_weights_by_region`'s rows."""
    lines = [f"### {title}", "", "| region | pixels | weight on the ego's map | on sent collaborator pixels | "
             "on unsent (zero) pixels | pixels a collaborator takes > 1/2 | ego feature norm | "
             "sent collaborator feature norm |", "|" + "---|" * 8]
    lines += [f"| {r['region']} | {r['pixels']} | {r['ego_weight']:.3f} | {r['sent_weight']:.3f} | "
              f"{r['unsent_weight']:.3f} | {r['collaborator_majority']:.3f} | {r['ego_norm']:.1f} | "
              f"{r['sent_norm']:.1f} |" for r in rows]
    return "\n".join(lines) + "\n"


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = probe_parser("revqom-fusion-weights", __doc__.split("\n")[0], "Where2comm")
    parser.add_argument("--comm_thre", type=float, help="Where2comm's communication threshold (default: the config's)")
    return parse_probe_args(parser, argv)


def _main(argv: list[str]) -> int:
    args = parse_args(argv)
    threshold = "" if args.comm_thre is None else f", threshold {args.comm_thre:g}"
    return print_and_write_tables(args, lambda model_dir: format_table(
        fusion_weights_by_region(model_dir, args.dataset_dir, args.max_frames, args.device, args.comm_thre),
        f"{Path(model_dir).name} ({args.max_frames} frames at most{threshold})"))


def main(argv: list[str] | None = None) -> int:
    return run_tool("revqom-fusion-weights", _main, argv)
