"""Paper-style figures of a trained ReVQom model: stage-1 code maps and a BEV detection picture.

``write_demo_figures`` (called by the demo) writes into ``out_dir``:

* ``codebook_assignment.png``: the stage-1 code index per BEV pixel of the ego vehicle
  and of the RSU for one test frame (as the paper's figure), with each code's share of
  the pixels in the legend; code 0 is light blue.
* ``bev_detection.png``: every agent's LiDAR points projected to the ego frame, ground
  truth boxes (green) and predictions (red) of the same frame.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch

LIGHT_BLUE = "#a6cee3"


def code_usage(indices: np.ndarray | torch.Tensor, num_codes: int) -> np.ndarray:
    """Percentage of pixels assigned to each code 0..K-1 (sums to 100)."""
    flat = np.asarray(indices.detach().cpu() if isinstance(indices, torch.Tensor) else indices).astype(np.int64).ravel()
    if flat.size == 0:
        raise ValueError("empty code map")
    if flat.min() < 0 or flat.max() >= num_codes:
        raise ValueError(f"code indices outside [0, {num_codes})")
    return 100.0 * np.bincount(flat, minlength=num_codes) / flat.size


def code_colormap(num_codes: int):
    """A discrete colormap of ``num_codes`` colours, code 0 light blue."""
    import matplotlib.pyplot as plt
    from matplotlib.colors import ListedColormap, to_rgba

    base = plt.get_cmap("tab20").colors[2:] + plt.get_cmap("tab20b").colors + plt.get_cmap("tab20c").colors
    colours = [to_rgba(LIGHT_BLUE)]
    if num_codes - 1 <= len(base):
        colours += [to_rgba(c) for c in base[: num_codes - 1]]
    else:
        colours += [plt.get_cmap("hsv")(t) for t in np.linspace(0, 1, num_codes - 1, endpoint=False)]
    return ListedColormap(colours[:num_codes], name=f"codes{num_codes}")


def codebook_assignment_figure(indices_vehicle: np.ndarray | torch.Tensor, indices_rsu: np.ndarray | torch.Tensor,
                               num_codes: int, path: Path, labels: tuple[str, str] = ("Vehicle", "RSU"),
                               max_legend: int = 12) -> Path:
    """Two stage-1 code maps [H, W] side by side, per-code usage (%) in each panel's legend."""
    plt = headless_pyplot()
    from matplotlib.patches import Patch

    cmap = code_colormap(num_codes)
    fig, axes = plt.subplots(1, 2, figsize=(11, 5.2))
    for ax, indices, label in zip(axes, (indices_vehicle, indices_rsu), labels):
        codes = np.asarray(indices.detach().cpu() if isinstance(indices, torch.Tensor) else indices)
        if codes.ndim != 2:
            raise ValueError(f"a code map must be [H, W], got shape {codes.shape}")
        usage = code_usage(codes, num_codes)
        ax.imshow(codes, cmap=cmap, vmin=-0.5, vmax=num_codes - 0.5, interpolation="nearest", origin="lower")
        ax.set_title(f"{label}: stage-1 codes ({int((usage > 0).sum())} of {num_codes} used)")
        ax.set_xticks([])
        ax.set_yticks([])
        top = [k for k in np.argsort(-usage, kind="stable") if usage[k] > 0][:max_legend]
        handles = [Patch(color=cmap(k), label=f"code {k}: {usage[k]:.1f}%") for k in top]
        rest = 100.0 - sum(usage[k] for k in top)
        if rest > 1e-9:
            handles.append(Patch(color="white", label=f"others: {rest:.1f}%"))
        ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.0, 1.0), fontsize=8, frameon=False)
    fig.suptitle(f"Codebook assignment (K={num_codes})")
    return save_figure(fig, path)


def _bev_outline(corners: np.ndarray) -> np.ndarray:
    """The BEV rectangle of OpenCOOD corners [8, 3] (bottom face, closed), [5, 2]."""
    return corners[[0, 1, 2, 3, 0], :2]


def bev_detection_figure(points: np.ndarray | torch.Tensor, gt_corners: np.ndarray | torch.Tensor,
                         pred_corners: np.ndarray | torch.Tensor | None, path: Path, title: str = "",
                         lidar_range: tuple[float, float, float, float] | None = None) -> Path:
    """BEV scatter of LiDAR points [P, >=3] (ego frame), GT boxes green, predictions red.

    ``lidar_range`` (x_min, y_min, x_max, y_max) sets the axes (default: the points' extent).
    """
    plt = headless_pyplot()
    from matplotlib.lines import Line2D

    def arr(x: Any) -> np.ndarray:
        if x is None:
            return np.zeros((0, 8, 3))
        return np.asarray(x.detach().cpu() if isinstance(x, torch.Tensor) else x, dtype=np.float64)

    pts, gt, pred = arr(points), arr(gt_corners), arr(pred_corners)
    fig, ax = plt.subplots(figsize=(8, 8))
    if len(pts):
        ax.scatter(pts[:, 0], pts[:, 1], s=0.3, c="0.35", linewidths=0, rasterized=True)
    for box in gt:
        outline = _bev_outline(box)
        ax.plot(outline[:, 0], outline[:, 1], color="limegreen", linewidth=1.4)
    for box in pred:
        outline = _bev_outline(box)
        ax.plot(outline[:, 0], outline[:, 1], color="red", linewidth=1.0)
    ax.plot([0], [0], marker="^", color="blue", markersize=8)
    if lidar_range is not None:
        ax.set_xlim(lidar_range[0], lidar_range[2])
        ax.set_ylim(lidar_range[1], lidar_range[3])
    ax.set_aspect("equal")
    ax.set_xlabel("x (m, ego frame)")
    ax.set_ylabel("y (m)")
    def shown(boxes: np.ndarray) -> int:
        if lidar_range is None or not len(boxes):
            return len(boxes)
        centre = boxes[:, :, :2].mean(axis=1)
        return int(((centre[:, 0] >= lidar_range[0]) & (centre[:, 0] <= lidar_range[2])
                    & (centre[:, 1] >= lidar_range[1]) & (centre[:, 1] <= lidar_range[3])).sum())

    ax.legend(handles=[Line2D([], [], color="limegreen", label=f"ground truth ({shown(gt)} in view, {len(gt)} all)"),
                       Line2D([], [], color="red", label=f"prediction ({shown(pred)} in view, {len(pred)} all)"),
                       Line2D([], [], color="blue", marker="^", linestyle="", label="ego")],
              loc="upper right", fontsize=9)
    ax.set_title(title or "BEV detections")
    return save_figure(fig, path)


def frame_points_in_ego_frame(dataset: Any, idx: int, agent_folders: list[str] | None = None) -> np.ndarray:
    """LiDAR points [P, 4] of the frame's agents (default: all), projected to the ego's LiDAR frame."""
    from opencood.utils.transformation_utils import x1_to_x2

    base = dataset.retrieve_base_data(idx)
    ego_pose = next(c for c in base.values() if c["ego"])["params"]["lidar_pose"]
    stacks = []
    for cav, content in base.items():
        if agent_folders is not None and cav not in agent_folders:
            continue
        points = np.asarray(content["lidar_np"], dtype=np.float64)
        matrix = x1_to_x2(content["params"]["lidar_pose"], ego_pose)
        xyz = np.c_[points[:, :3], np.ones(len(points))] @ matrix.T
        stacks.append(np.c_[xyz[:, :3], points[:, 3:]])
    return np.vstack(stacks) if stacks else np.zeros((0, 4))


def _load_model(model_dir: Path, dataset_dir: Path, device: torch.device):
    from .builder import build_model
    from .checkpoint import load_strict, resolve_checkpoint
    from .datasets import build_dataset
    from .hypes import load_hypes

    hypes = load_hypes(model_dir / "config.yaml")
    hypes["validate_dir"] = str(dataset_dir)
    model = build_model(hypes)
    load_strict(model, resolve_checkpoint(str(model_dir)))
    model.to(device).eval()
    dataset = build_dataset(hypes, visualize=False, train=False)
    return hypes, model, dataset


def _pick_frame(dataset: Any) -> tuple[int, list[dict[str, Any]]]:
    """The first frame whose agents include the RSU (else the first frame with a collaborator, else 0)."""
    from .visibility import frame_agents

    fallback = None
    for idx in range(len(dataset)):
        agents = frame_agents(dataset, idx)
        if any(a["rsu"] for a in agents[1:]) and not agents[0]["rsu"]:
            return idx, agents
        if fallback is None and len(agents) > 1:
            fallback = (idx, agents)
    return fallback if fallback is not None else (0, frame_agents(dataset, 0))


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
    from .compat import apply_compat_shims, evaluation_gt_range
    from .config import settings_from_hypes, uses_revqom
    from .inference import _inference_fn
    from .slots import codec_slots
    from .train import to_device

    apply_compat_shims()
    out_dir, dataset_dir = Path(out_dir), Path(dataset_dir)
    available: dict[str, Path] = {}
    for name, model_dir in model_dirs.items():
        model_dir = Path(model_dir)
        if (model_dir / "config.yaml").is_file() and any(model_dir.glob("net_epoch*.pth")):
            available[name] = model_dir
        else:
            print(f"figures: skipping {name!r}: no trained model in {model_dir} (config.yaml + net_epoch*.pth)")
    if not available:
        print("figures: no trained model dir found; no figures written")
        return []
    name = "revqom" if "revqom" in available else next(iter(available))
    device = torch.device("cuda" if torch.cuda.is_available() and device_name != "cpu" else "cpu")
    hypes, model, dataset = _load_model(available[name], dataset_dir, device)
    idx, agents = _pick_frame(dataset)
    batch = to_device(dataset.collate_batch_test([dataset[idx]]), device)
    record_len = batch["ego"].get("record_len")
    if record_len is not None and int(record_len[0]) != len(agents):
        raise RuntimeError(f"frame {idx}: {int(record_len[0])} agents in the batch, expected {len(agents)}")
    with torch.no_grad(), evaluation_gt_range(hypes):
        pred_box, _score, gt_box = _inference_fn(hypes)(batch, model, dataset)

    written: list[Path] = []
    slots = codec_slots(model)
    if name == "revqom" and uses_revqom(hypes) and slots and slots[0].last is not None \
            and slots[0].last.indices is not None:
        indices = slots[0].last.indices  # [N, n_q, H, W]
        other = next((a for a in agents[1:] if a["rsu"]), agents[1] if len(agents) > 1 else None)
        if other is None:
            print(f"figures: frame {idx} has no collaborator; codebook_assignment.png not written")
        else:
            right = "RSU" if other["rsu"] else f"CAV {other['folder']}"
            written.append(codebook_assignment_figure(
                indices[0, 0], indices[other["row"], 0], settings_from_hypes(hypes).codebook_size,
                out_dir / "codebook_assignment.png", labels=(f"Vehicle {agents[0]['folder']} (ego)", right)))
    else:
        print(f"figures: {name!r} has no ReVQom codec; codebook_assignment.png not written")

    points = frame_points_in_ego_frame(dataset, idx, [a["folder"] for a in agents])
    rng = hypes["preprocess"]["cav_lidar_range"]
    points = points[(points[:, 0] >= rng[0]) & (points[:, 0] <= rng[3]) & (points[:, 1] >= rng[1])
                    & (points[:, 1] <= rng[4])]
    title = f"{name}: frame {idx} of {dataset_dir.name}, agents {', '.join(a['folder'] for a in agents)}"
    written.append(bev_detection_figure(points, gt_box, pred_box, out_dir / "bev_detection.png", title,
                                        lidar_range=(rng[0], rng[1], rng[3], rng[4])))
    for path in written:
        print(f"figures: wrote {path}")
    return written


def headless_pyplot() -> Any:
    """``matplotlib.pyplot`` on the non-interactive Agg backend (no display needed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig: Any, path: str | Path) -> Path:
    """Lay out, write (creating the folder) and close a matplotlib figure."""
    import matplotlib.pyplot as plt

    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
