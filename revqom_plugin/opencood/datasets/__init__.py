"""Our implementations of OpenCOOD dataset classes that the installed OpenCOOD lacks.

OpenCOOD's ``build_dataset`` only builds the names written in a list inside it, so the
tools build datasets through :func:`build_dataset` here: a name this package provides
(:data:`PROVIDED_DATASETS`) is built by our class where the installed OpenCOOD does not
have it (a fork such as Where2comm's keeps its own); every other name goes to OpenCOOD's
``build_dataset`` unchanged. OpenCOOD itself is not modified.
"""

from __future__ import annotations

import importlib
import os
from typing import Any

from ..compat import apply_compat_shims

#: dataset class name -> our module (relative to this package) that defines it
PROVIDED_DATASETS: dict[str, str] = {
    "IntermediateFusionDatasetDAIR": "intermediate_fusion_dataset_dair",
}

FORCE_ENV = "REVQOM_FORCE_OWN_DATASETS"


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


def build_dataset(hypes: dict, visualize: bool = False, train: bool = True) -> Any:
    """OpenCOOD's ``build_dataset`` that also knows the datasets this package provides."""
    name = hypes["fusion"]["core_method"]
    if resolve_dataset(name) == "revqom_plugin":
        module = importlib.import_module(f"{__name__}.{PROVIDED_DATASETS[name]}")
        return getattr(module, name)(params=hypes, visualize=visualize, train=train)
    from opencood.data_utils.datasets import build_dataset as opencood_build_dataset

    return opencood_build_dataset(hypes, visualize=visualize, train=train)
