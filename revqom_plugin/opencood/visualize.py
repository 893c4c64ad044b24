"""Per-frame pictures and arrays of an evaluation (``revqom-infer --save_vis DIR --save_npy``).

For each of the first ``vis_frames`` frames, :class:`FrameOutputs` writes into the vis folder

* ``bev_<frame>.png``: every agent's LiDAR points in the ego frame (one colour per agent),
  ground-truth boxes and the model's predictions (:func:`~revqom_plugin.plots.bev_detection_figure`);
* ``codes_<frame>.png`` (ReVQom models): every agent's code maps, one column per stage,
  with a colour bar (:func:`~revqom_plugin.plots.code_maps_figure`);

and, for every frame, into the npy folder OpenCOOD's ``<frame>_pcd.npy``, ``<frame>_pred.npy``
and ``<frame>_gt.npy`` (its ``save_prediction_gt``) plus ``<frame>_score.npy`` and, for ReVQom
models, ``<frame>_codes.npy`` (the codes the agents sent, [agents, n_q, H, W] int).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch

from ..plots import bev_detection_figure, code_maps_figure
from .frames import frame_agents, frame_points_by_agent
from .slots import CodecSlot


def agent_label(agent: dict[str, Any], ego: bool) -> str:
    """``ego (1000)``, ``RSU 9000`` or ``CAV 1001``."""
    if ego:
        return f"ego ({agent['folder']})"
    return f"{'RSU' if agent['rsu'] else 'CAV'} {agent['folder']}"


class FrameOutputs:
    """Writes the pictures (first ``vis_frames`` frames) and arrays (every frame) of an evaluation.

    Args:
        hypes: the model's hypes (``preprocess.cav_lidar_range`` sets the view).
        vis_dir: folder of the PNGs, or None for none.
        npy_dir: folder of the arrays, or None for none.
        vis_frames: how many frames get pictures (the first ones).
    """

    def __init__(self, hypes: dict, vis_dir: Path | None, npy_dir: Path | None, vis_frames: int = 10) -> None:
        self.vis_dir = None if vis_dir is None else Path(vis_dir)
        self.npy_dir = None if npy_dir is None else Path(npy_dir)
        self.vis_frames = vis_frames
        rng = hypes["preprocess"]["cav_lidar_range"]
        self.view = (float(rng[0]), float(rng[1]), float(rng[3]), float(rng[4]))
        self.written: list[Path] = []
        for folder in (self.vis_dir, self.npy_dir):
            if folder is not None:
                folder.mkdir(parents=True, exist_ok=True)

    @property
    def active(self) -> bool:
        return self.vis_dir is not None or self.npy_dir is not None

    def add(self, dataset: Any, idx: int, pred_box: torch.Tensor | None, pred_score: torch.Tensor | None,
            gt_box: torch.Tensor, slots: list[CodecSlot], title: str = "") -> None:
        """The outputs of frame ``idx`` (batch of one frame; ``slots`` hold its forward)."""
        pictures = self.vis_dir is not None and idx < self.vis_frames
        if not pictures and self.npy_dir is None:
            return
        agents = frame_agents(dataset, idx)
        points = frame_points_by_agent(dataset, idx)
        named = [(agent_label(a, i == 0), points[a["folder"]]) for i, a in enumerate(agents) if a["folder"] in points]
        codes = None
        if slots and slots[0].last is not None and slots[0].last.indices is not None:
            codes = slots[0].last.indices.cpu().numpy()
        pred = np.zeros((0, 8, 3)) if pred_box is None else pred_box.detach().cpu().numpy()
        score = np.zeros(0) if pred_score is None else pred_score.detach().cpu().numpy()
        gt = gt_box.detach().cpu().numpy()
        if pictures:
            self._pictures(idx, named, pred, gt, codes, slots, title)
        if self.npy_dir is not None:
            self._arrays(idx, named, pred, score, gt, codes)

    def _pictures(self, idx: int, named: list[tuple[str, np.ndarray]], pred: np.ndarray, gt: np.ndarray,
                  codes: np.ndarray | None, slots: list[CodecSlot], title: str) -> None:
        assert self.vis_dir is not None
        heading = f"{title + ': ' if title else ''}frame {idx}"
        self.written.append(bev_detection_figure(named, gt, pred, self.vis_dir / f"bev_{idx:04d}.png", heading,
                                                 lidar_range=self.view))
        if codes is not None and len(codes) == len(named):
            x0, y0, x1, y1 = self.view
            self.written.append(code_maps_figure(codes, [label for label, _ in named],
                                                 slots[0].codec.quantizer.codebook_size,
                                                 self.vis_dir / f"codes_{idx:04d}.png",
                                                 f"{heading}: RVQ codes of every agent", extent=(x0, x1, y0, y1)))

    def _arrays(self, idx: int, named: list[tuple[str, np.ndarray]], pred: np.ndarray, score: np.ndarray,
                gt: np.ndarray, codes: np.ndarray | None) -> None:
        from opencood.tools.inference_utils import save_prediction_gt

        assert self.npy_dir is not None
        cloud = np.vstack([pts for _, pts in named]) if named else np.zeros((0, 4))
        save_prediction_gt(torch.from_numpy(pred), torch.from_numpy(gt), torch.from_numpy(cloud), idx,
                           str(self.npy_dir))
        np.save(self.npy_dir / f"{idx:04d}_score.npy", score)
        if codes is not None:
            np.save(self.npy_dir / f"{idx:04d}_codes.npy", codes.astype(np.int32))
