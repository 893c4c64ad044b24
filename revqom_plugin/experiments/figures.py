"""Paper-style figures of a trained ReVQom model: stage-1 code maps and a BEV detection picture.

``write_demo_figures`` (called by the demo) writes into ``out_dir``:

* ``codebook_assignment.png``: the stage-1 code index per BEV pixel of the ego vehicle
  and of the RSU for one test frame (as the paper's figure), with each code's share of
  the pixels in the legend; code 0 is light blue.
* ``bev_detection.png``: every agent's LiDAR points projected to the ego frame, ground
  truth boxes (green) and predictions (red) of the same frame.

The drawing is :mod:`revqom_plugin.plots`'; this module loads the model and the frame.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch

from ..opencood.batch import resolve_device, to_device
from ..opencood.datasets import build_dataset
from ..opencood.frames import frame_points_by_agent, frame_with_rsu
from ..opencood.inference import inference_function, load_trained_model
from ..opencood.shims import require_opencood
from ..opencood.slots import codec_slots
from ..opencood.stack import evaluation_gt_range
from ..opencood.visualize import agent_label
from ..plots import bev_detection_figure, codebook_assignment_figure


def _trained_dirs(model_dirs: dict[str, Path]) -> dict[str, Path]:
    """The model dirs that hold a trained model (config.yaml + net_epoch*.pth); others are reported."""
    available: dict[str, Path] = {}
    for name, model_dir in model_dirs.items():
        model_dir = Path(model_dir)
        if (model_dir / "config.yaml").is_file() and any(model_dir.glob("net_epoch*.pth")):
            available[name] = model_dir
        else:
            print(f"figures: skipping {name!r}: no trained model in {model_dir} (config.yaml + net_epoch*.pth)")
    return available


def _code_map_figure(slots: list[Any], agents: list[dict[str, Any]], codebook_size: int, idx: int,
                     out_dir: Path, extent: tuple[float, float, float, float]) -> list[Path]:
    """The stage-1 code maps of the ego and of its RSU (else another collaborator) from the last forward."""
    indices = slots[0].last.indices.cpu().numpy()  # [N, n_q, H, W]
    other = next((a for a in agents[1:] if a["rsu"]), agents[1] if len(agents) > 1 else None)
    if other is None:
        print(f"figures: frame {idx} has no collaborator; codebook_assignment.png not written")
        return []
    return [codebook_assignment_figure(indices[0, 0], indices[other["row"], 0], codebook_size,
                                       out_dir / "codebook_assignment.png",
                                       labels=(agent_label(agents[0], True), agent_label(other, False)),
                                       extent=extent)]


def write_demo_figures(model_dirs: dict[str, Path], out_dir: Path, dataset_dir: Path,
                       device_name: str = "") -> list[Path]:
    """``codebook_assignment.png`` and ``bev_detection.png`` of the ReVQom model on one test frame.

    Args:
        model_dirs: method name -> model dir written by ``revqom-train`` (``'revqom'``
            gives both figures; without it, the BEV picture uses the first other dir
            that exists). Missing dirs are skipped with a message.
        out_dir: where the PNGs go.
        dataset_dir: the split (e.g. ``.../test``) the frame is taken from.
    Returns the written paths.
    """
    require_opencood()
    out_dir, dataset_dir = Path(out_dir), Path(dataset_dir)
    available = _trained_dirs(model_dirs)
    if not available:
        print("figures: no trained model dir found; no figures written")
        return []
    name = "revqom" if "revqom" in available else next(iter(available))
    device = resolve_device(device_name)
    hypes, settings, model = load_trained_model(available[name], str(dataset_dir), device)
    dataset = build_dataset(hypes, visualize=False, train=False)
    idx, agents = frame_with_rsu(dataset)
    batch = to_device(dataset.collate_batch_test([dataset[idx]]), device)
    record_len = batch["ego"].get("record_len")
    if record_len is not None and int(record_len[0]) != len(agents):
        raise RuntimeError(f"frame {idx}: {int(record_len[0])} agents in the batch, expected {len(agents)}")
    with torch.no_grad(), evaluation_gt_range(hypes):
        pred_box, _score, gt_box = inference_function(hypes)(batch, model, dataset)

    rng = hypes["preprocess"]["cav_lidar_range"]
    written: list[Path] = []
    slots = codec_slots(model)
    if name == "revqom" and settings is not None and slots and slots[0].last is not None:
        written += _code_map_figure(slots, agents, settings.codebook_size, idx, out_dir,
                                    extent=(rng[0], rng[3], rng[1], rng[4]))
    else:
        print(f"figures: {name!r} has no ReVQom codec; codebook_assignment.png not written")

    points = frame_points_by_agent(dataset, idx)
    named = [(agent_label(a, i == 0), points[a["folder"]]) for i, a in enumerate(agents)]
    title = f"{name}: frame {idx} of {dataset_dir.name}"
    written.append(bev_detection_figure(named, gt_box.cpu().numpy(),
                                        None if pred_box is None else pred_box.cpu().numpy(),
                                        out_dir / "bev_detection.png", title,
                                        lidar_range=(rng[0], rng[1], rng[3], rng[4])))
    for path in written:
        print(f"figures: wrote {path}")
    return written
