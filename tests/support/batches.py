"""Model inputs for tests: OpenCOOD's first batch of a split, and random pillars on a small grid."""

from __future__ import annotations

import numpy as np
import torch


def first_batch(hypes: dict, train: bool = True) -> dict:
    """OpenCOOD's first collated batch (batch size 1, numpy seeded 0) of the hypes' training
    split (``train``: training collate, augmentation on) or validation split (test collate)."""
    from opencood.data_utils.datasets import build_dataset

    np.random.seed(0)
    dataset = build_dataset(hypes, visualize=False, train=train)
    collate = dataset.collate_batch_train if train else dataset.collate_batch_test
    loader = torch.utils.data.DataLoader(dataset, batch_size=1, shuffle=False, num_workers=0, collate_fn=collate)
    return next(iter(loader))


def synthetic_pillars(record_len: list[int], grid: int | tuple[int, int] = 32, pillars: int = 60, points: int = 8,
                      voxel: float | tuple[float, float] = 0.4, seed: int = 0, max_cav: int | None = None,
                      origin: tuple[float, float] | None = None) -> dict:
    """``batch['ego']``-style input with random pillars for every agent.

    Each agent gets ``pillars`` distinct cells of a BEV map of ``grid`` cells (nx, ny; one
    number: square) of ``voxel`` metres (vx, vy) whose corner cell starts at ``origin``
    (x0, y0) metres (default: the map centred on the origin). Each cell holds 1..``points``
    points inside it (z in [-2, 0] m, intensity in [0, 1]; unused point slots are zero).
    ``max_cav`` adds an identity ``pairwise_t_matrix`` [B, max_cav, max_cav, 4, 4].
    """
    nx, ny = (grid, grid) if isinstance(grid, int) else grid
    vx, vy = (voxel, voxel) if isinstance(voxel, (int, float)) else voxel
    x0, y0 = (-nx * vx / 2, -ny * vy / 2) if origin is None else origin
    gen = torch.Generator().manual_seed(seed)
    feats, coords, counts = [], [], []
    for agent in range(sum(record_len)):
        cells = torch.randperm(nx * ny, generator=gen)[:pillars]
        y, x = cells // nx, cells % nx
        coords.append(torch.stack([torch.full_like(x, agent), torch.zeros_like(x), y, x], 1))
        num = torch.randint(1, points + 1, (pillars,), generator=gen)
        pts = torch.rand(pillars, points, 4, generator=gen)
        pts[..., 0] = (x[:, None] + pts[..., 0]) * vx + x0
        pts[..., 1] = (y[:, None] + pts[..., 1]) * vy + y0
        pts[..., 2] = pts[..., 2] * 2.0 - 2.0
        pts[torch.arange(points)[None, :].expand(pillars, points) >= num[:, None]] = 0.0
        feats.append(pts)
        counts.append(num)
    batch = {"processed_lidar": {"voxel_features": torch.cat(feats), "voxel_coords": torch.cat(coords).int(),
                                 "voxel_num_points": torch.cat(counts)},
             "record_len": torch.tensor(record_len)}
    if max_cav is not None:
        batch["pairwise_t_matrix"] = torch.eye(4).expand(len(record_len), max_cav, max_cav, 4, 4).clone()
    return batch
