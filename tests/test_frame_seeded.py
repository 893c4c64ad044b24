"""Repeatable evaluation data: :class:`FrameSeededDataset` and ``build_dataset(train=False)``."""

from __future__ import annotations

import pickle
import random
from pathlib import Path

import numpy as np
import pytest
import torch

from revqom_plugin.opencood.datasets import FrameSeededDataset


class ShufflingFrames:
    """Stands in for an OpenCOOD dataset: every read draws from the global generators."""

    name = "shuffling"

    def __len__(self) -> int:
        return 4

    def __getitem__(self, index: int) -> tuple[np.ndarray, float]:
        return np.random.permutation(10) + 100 * index, random.random()


def test_items_repeat_in_any_order_and_leave_global_state() -> None:
    seeded = FrameSeededDataset(ShufflingFrames(), frame_seed=3)
    np.random.seed(1)
    random.seed(1)
    before = np.random.get_state()[1].copy(), random.getstate()
    forward = [seeded[i] for i in range(len(seeded))]
    backward = [seeded[i] for i in reversed(range(len(seeded)))][::-1]
    assert np.array_equal(np.random.get_state()[1], before[0]) and random.getstate() == before[1]
    for (perm_a, x_a), (perm_b, x_b) in zip(forward, backward):
        assert np.array_equal(perm_a, perm_b) and x_a == x_b
    assert not np.array_equal(forward[0][0] + 100, forward[1][0])  # frames draw different streams
    other = FrameSeededDataset(ShufflingFrames(), frame_seed=4)
    assert any(not np.array_equal(other[i][0], forward[i][0]) for i in range(len(seeded)))
    unseeded = ShufflingFrames()
    assert any(not np.array_equal(unseeded[0][0], unseeded[0][0]) for _ in range(5))  # the problem it solves


def test_forwarding_pickling_and_bad_seed() -> None:
    seeded = FrameSeededDataset(ShufflingFrames(), frame_seed=2)
    assert seeded.name == "shuffling" and len(seeded) == 4
    with pytest.raises(AttributeError):
        seeded.no_such_attribute  # noqa: B018
    copy = pickle.loads(pickle.dumps(seeded))  # what a spawned DataLoader worker gets
    assert np.array_equal(copy[2][0], seeded[2][0])
    with pytest.raises(ValueError, match="frame_seed"):
        FrameSeededDataset(ShufflingFrames(), frame_seed=-1)


def test_opencood_evaluation_frames_repeat(tmp_path: Path) -> None:
    pytest.importorskip("opencood")
    pytest.importorskip("open3d")
    from support.opv2v import tiny_hypes, write_tiny_opv2v

    from revqom_plugin.opencood.datasets import build_dataset

    write_tiny_opv2v(tmp_path, "train", scenarios=1, frames=2, cavs=3, seed=3)
    write_tiny_opv2v(tmp_path, "validate", scenarios=1, frames=2, cavs=3, seed=4)
    hypes = tiny_hypes("point_pillar_intermediate", tmp_path)
    evaluation = build_dataset(hypes, visualize=False, train=False)
    assert isinstance(evaluation, FrameSeededDataset)
    assert not isinstance(build_dataset(hypes, visualize=False, train=True), FrameSeededDataset)

    def voxels(dataset: object, index: int) -> torch.Tensor:
        item = dataset.collate_batch_test([dataset[index]])["ego"]
        return item["processed_lidar"]["voxel_features"]

    first = voxels(evaluation, 0)
    voxels(evaluation, 1)
    assert torch.equal(voxels(evaluation, 0), first)
    assert not torch.equal(voxels(evaluation.dataset, 0), voxels(evaluation.dataset, 0))  # OpenCOOD shuffles
    reseeded = build_dataset(hypes, visualize=False, train=False, frame_seed=1)
    assert not torch.equal(voxels(reseeded, 0), first)
