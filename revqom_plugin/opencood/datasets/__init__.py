"""Our implementations of OpenCOOD dataset classes that the installed OpenCOOD lacks.

OpenCOOD's ``build_dataset`` only builds the names written in a list inside it, so the
tools build datasets through :func:`build_dataset` here: a name this package provides
(:data:`PROVIDED_DATASETS`) is built by our class where the installed OpenCOOD does not
have it (a fork such as Where2comm's keeps its own); every other name goes to OpenCOOD's
``build_dataset`` unchanged. OpenCOOD itself is not modified.

Evaluation datasets (``train=False``) come wrapped in :class:`FrameSeededDataset`:
OpenCOOD's datasets shuffle every agent's points on every read, test time included,
from numpy's global generator, and with ``max_points_per_voxel`` the shuffle decides
which points a full pillar keeps. Unseeded, two evaluations of one checkpoint differ
(AP@0.5 by up to 0.002 on the synthetic test split, and a few codes near a tie flip).
"""

from __future__ import annotations

import importlib
import os
import random
from pathlib import Path
from typing import Any

import numpy as np
from torch.utils.data import Dataset

from ...errors import UserError
from ..shims import apply_compat_shims

#: dataset class name -> our module (relative to this package) that defines it
PROVIDED_DATASETS: dict[str, str] = {
    "IntermediateFusionDatasetDAIR": "intermediate_fusion_dataset_dair",
}

FORCE_ENV = "REVQOM_FORCE_OWN_DATASETS"


class DatasetError(UserError, ValueError):
    """A data folder is missing, empty, or not in the layout the dataset reads."""


def check_opv2v_split(path: str | os.PathLike, key: str) -> None:
    """Refuse an OPV2V-layout split folder that OpenCOOD could not read, naming what is wrong.

    Expected: ``<split>/<scenario>/<agent id>/<6-digit timestamp>.yaml`` (and ``.pcd``).

    Raises:
        DatasetError: the folder does not exist, or holds no scenario with an agent folder
            of ``.yaml`` frames (where OpenCOOD fails with a bare ``IndexError``).
    """
    folder = Path(path)
    expected = "<scenario>/<agent id>/<timestamp>.yaml and .pcd (the OPV2V layout)"
    if not folder.is_dir():
        raise DatasetError(f"{key}: {folder} does not exist or is not a folder; expected one holding {expected}")
    scenarios = [p for p in folder.iterdir() if p.is_dir()]
    if not scenarios:
        raise DatasetError(f"{key}: {folder} holds no scenario folder; expected {expected}")
    for scenario in scenarios:
        agents = [p for p in scenario.iterdir() if p.is_dir()]
        if not agents:
            raise DatasetError(f"{key}: scenario {scenario} holds no agent folder; expected {expected}")
        if not any(next(agent.glob("*.yaml"), None) for agent in agents):
            raise DatasetError(f"{key}: no agent folder of scenario {scenario} holds a .yaml frame; expected {expected}")


def _installed_class(name: str) -> Any:
    apply_compat_shims()
    package = importlib.import_module("opencood.data_utils.datasets")
    registry = getattr(package, "__all__", None)
    return registry.get(name) if isinstance(registry, dict) else getattr(package, name, None)


def resolve_dataset(name: str, force: bool | None = None) -> str:
    """Where ``fusion.core_method: <name>`` comes from: "installed", "revqom_plugin" or "unknown".

    Args:
        name: a dataset class name.
        force: prefer ours even where OpenCOOD has the name (default: the environment
            variable ``REVQOM_FORCE_OWN_DATASETS=1``), for testing.
    """
    if force is None:
        force = os.environ.get(FORCE_ENV, "") == "1"
    installed = _installed_class(name) is not None
    if name in PROVIDED_DATASETS and (force or not installed):
        return "revqom_plugin"
    return "installed" if installed else "unknown"


class FrameSeededDataset(Dataset):
    """A dataset whose item ``i`` is the same on every read, in any worker and any order.

    Each ``dataset[i]`` runs with numpy's and Python's global generators seeded from
    ``(frame_seed, i)`` and restores their states afterwards, so the caller's random
    streams are untouched. Every other attribute (``collate_batch_test``,
    ``post_process``, ``post_processor``, ...) is the wrapped dataset's.

    Args:
        dataset: an OpenCOOD-style dataset (``__len__``, ``__getitem__``).
        frame_seed: the seed (>= 0) that, with the frame index, fixes each frame's draws.
    """

    def __init__(self, dataset: Any, frame_seed: int = 0) -> None:
        if frame_seed < 0:
            raise ValueError(f"frame_seed must be >= 0, got {frame_seed}")
        self.dataset = dataset
        self.frame_seed = frame_seed

    def __len__(self) -> int:
        return len(self.dataset)

    def __getitem__(self, index: int) -> Any:
        numpy_state, python_state = np.random.get_state(), random.getstate()
        np.random.seed([self.frame_seed, index])
        random.seed(f"{self.frame_seed}/{index}")
        try:
            return self.dataset[index]
        finally:
            np.random.set_state(numpy_state)
            random.setstate(python_state)

    def __getattr__(self, name: str) -> Any:
        if name == "dataset":  # not set yet (unpickling in a spawned worker): no recursion
            raise AttributeError(name)
        return getattr(self.dataset, name)


def build_dataset(hypes: dict, visualize: bool = False, train: bool = True, frame_seed: int = 0) -> Any:
    """OpenCOOD's ``build_dataset`` that also knows the datasets this package provides.

    With ``train=False`` the dataset is a :class:`FrameSeededDataset` (seed
    ``frame_seed``): evaluations are repeatable. Training datasets keep their randomness.

    Raises:
        DatasetError: the split folder of an OpenCOOD dataset is missing or empty.
    """
    name = hypes["fusion"]["core_method"]
    origin = resolve_dataset(name)
    key = "root_dir" if train else "validate_dir"
    split = hypes.get(key)
    if origin == "installed" and split is not None and not Path(str(split)).is_file():  # a file: a fork's split list
        check_opv2v_split(split, key)
    if origin == "revqom_plugin":
        module = importlib.import_module(f"{__name__}.{PROVIDED_DATASETS[name]}")
        dataset = getattr(module, name)(params=hypes, visualize=visualize, train=train)
    else:
        from opencood.data_utils.datasets import build_dataset as opencood_build_dataset

        dataset = opencood_build_dataset(hypes, visualize=visualize, train=train)
    return dataset if train else FrameSeededDataset(dataset, frame_seed)
