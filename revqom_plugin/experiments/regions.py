"""Ground-truth car regions of the BEV map, frame by frame: what the map probes
(``revqom-codec-error``, ``revqom-fusion-weights``) tally their sums over.

A region is the BEV bounding rectangle of one ground-truth car, labelled with its visibility
subset (``ego_visible`` / ``collab_only`` / ``unseen``, docs/opencood.md; ``car`` for data
without hit counts), or ``background`` (every other pixel).
"""

from __future__ import annotations

import argparse
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Sequence

import numpy as np
import torch
from torch.utils.data import DataLoader
from tqdm import tqdm

from ..opencood.batch import to_device
from ..opencood.datasets import build_dataset
from ..opencood.frames import frame_visibility_labels
from ..opencood.inference import inference_function
from ..opencood.stack import evaluation_gt_range

BACKGROUND = "background"
CAR = "car"  # a box of data without per-agent hit counts


def pixel_regions(corners: np.ndarray, labels: Sequence[str], lidar_range: Sequence[float],
                  shape: tuple[int, int]) -> np.ndarray:
    """Region label of every pixel of an (H, W) BEV map over ``lidar_range`` (metres;
    rows along y, columns along x, as PointPillars scatters): the label of the box whose
    BEV bounding rectangle covers the pixel (a later box wins), else ``background``.
    ``corners``: (N, 8, 3) box corners in the map's frame, metres."""
    height, width = shape
    x_min, y_min, x_max, y_max = lidar_range[0], lidar_range[1], lidar_range[3], lidar_range[4]
    size_x, size_y = (x_max - x_min) / width, (y_max - y_min) / height
    regions = np.full((height, width), BACKGROUND, dtype=object)
    for box, label in zip(np.asarray(corners, dtype=float), labels):
        (x0, y0), (x1, y1) = box[:, :2].min(0), box[:, :2].max(0)
        c0, c1 = int(np.floor((x0 - x_min) / size_x)), int(np.floor((x1 - x_min) / size_x))
        r0, r1 = int(np.floor((y0 - y_min) / size_y)), int(np.floor((y1 - y_min) / size_y))
        if c1 < 0 or r1 < 0 or c0 >= width or r0 >= height:
            continue
        regions[max(r0, 0):min(r1, height - 1) + 1, max(c0, 0):min(c1, width - 1) + 1] = label
    return regions


def labelled_frames(model: torch.nn.Module, hypes: dict, max_frames: int, device: torch.device,
                    desc: str) -> Iterator[tuple[np.ndarray, list[str]]]:
    """Runs ``model`` over the first ``max_frames`` frames of ``hypes["validate_dir"]``
    (batch 1, OpenCOOD's inference for the fusion method, no gradients) and yields each
    frame's ground truth as ``(corners (N, 8, 3) in the ego frame, metres; region labels)``,
    after the forward pass, so that hooks on the model hold that frame's tensors. The ground
    truth is the one ``revqom-infer`` scores against (``evaluation_gt_range``)."""
    infer = inference_function(hypes)
    with torch.no_grad(), evaluation_gt_range(hypes):
        dataset = build_dataset(hypes, visualize=False, train=False)
        loader = DataLoader(dataset, batch_size=1, shuffle=False, num_workers=0, collate_fn=dataset.collate_batch_test)
        total = min(max_frames, len(loader))
        for i, batch in enumerate(tqdm(loader, total=total, desc=desc, leave=False)):
            if i >= total:
                break
            batch = to_device(batch, device)
            _, _, gt_box = infer(batch, model, dataset)
            labels = frame_visibility_labels(dataset, i, batch, gt_box) or [CAR] * len(gt_box)
            yield gt_box.cpu().numpy(), labels


def print_and_write_tables(args: argparse.Namespace, table_of: Callable[[str], str]) -> int:
    """Prints ``table_of(model_dir)`` for every ``args.model_dir`` and, with ``args.out``,
    writes the tables there (its folder made); the exit status 0."""
    tables = []
    for model_dir in args.model_dir:
        tables.append(table_of(model_dir))
        print(tables[-1])
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text("\n".join(tables))
    return 0


def probe_parser(prog: str, description: str, models: str) -> argparse.ArgumentParser:
    """The options of every map probe: model dirs (``models`` says which kind), ``--dataset_dir``,
    ``--max_frames``, ``--device`` and ``--out``; parse with :func:`parse_probe_args`."""
    parser = argparse.ArgumentParser(prog=prog, description=description)
    parser.add_argument("model_dir", nargs="+", help=f"{models} model dirs (config.yaml and a checkpoint)")
    parser.add_argument("--dataset_dir", help="the split to run on (default: each config's validate_dir)")
    parser.add_argument("--max_frames", type=int, default=30, help="frames from the split's start (default 30)")
    parser.add_argument("--device", default="", help="cpu, cuda or cuda:N (default: cuda:0 when available, else cpu)")
    parser.add_argument("--out", help="also write the tables to this markdown file")
    return parser


def parse_probe_args(parser: argparse.ArgumentParser, argv: list[str] | None) -> argparse.Namespace:
    """``parser``'s arguments, ``--max_frames`` checked to be >= 1."""
    args = parser.parse_args(argv)
    if args.max_frames < 1:
        parser.error("--max_frames must be >= 1")
    return args
