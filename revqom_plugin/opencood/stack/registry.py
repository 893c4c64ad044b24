"""OpenCOOD's model and loss registries, with an error instead of ``exit(0)``.

``train_utils.create_model`` / ``create_loss`` (opencoodx and main alike) import
``opencood.models.<core_method>`` (``opencood.loss.<core_method>``) and take the class whose
lower-cased name is ``core_method`` without underscores; when there is none they print a
line and call ``exit(0)``, so a test run or a script can look green while nothing ran.
Here that becomes a ``ValueError`` naming the key. The functions are unwrapped first
(``inspect.unwrap``), so OpenCOOD's own registries are used even while
:mod:`revqom_plugin.opencood.launcher` has put the plug-in's in their place.
"""

from __future__ import annotations

import importlib
import inspect
from collections.abc import Callable, Mapping
from typing import Any

import torch

from ..hypes import HypesError
from ..shims import apply_compat_shims


def create_opencood_model(hypes: Mapping[str, Any]) -> torch.nn.Module:
    """Build ``hypes['model']`` with OpenCOOD's ``train_utils.create_model``.

    Raises:
        HypesError: (a ``ValueError``) naming ``model.core_method`` when OpenCOOD has no such model (where
            OpenCOOD itself would print a message and call ``exit(0)``, or fail with a
            bare ``ModuleNotFoundError``), or when the model's constructor calls
            ``sys.exit``.
    """
    apply_compat_shims()
    from opencood.tools import train_utils

    return _call_registry(inspect.unwrap(train_utils.create_model), hypes, "model", "opencood.models")


def create_opencood_loss(hypes: Mapping[str, Any]) -> torch.nn.Module:
    """Build ``hypes['loss']`` with OpenCOOD's ``train_utils.create_loss``.

    Raises:
        HypesError: naming ``loss.core_method``, as :func:`create_opencood_model`.
    """
    apply_compat_shims()
    from opencood.tools import train_utils

    return _call_registry(inspect.unwrap(train_utils.create_loss), hypes, "loss", "opencood.loss")


def _registry_has(package: str, core_method: str) -> bool:
    """Whether ``package.core_method`` defines the name ``create_model`` would pick."""
    try:
        lib = importlib.import_module(f"{package}.{core_method}")
    except ImportError:
        return False
    target = core_method.replace("_", "").lower()
    return any(name.lower() == target for name in vars(lib))


def _call_registry(
    factory: Callable[[Mapping[str, Any]], Any], hypes: Mapping[str, Any], section: str, package: str
) -> Any:
    core_method = hypes[section]["core_method"]
    unknown = (
        f"{section}.core_method {core_method!r} is not provided by the installed OpenCOOD "
        f"(expected module {package}.{core_method} with a class named "
        f"{str(core_method).replace('_', '')!r}, case-insensitive)"
    )
    try:
        return factory(hypes)
    except SystemExit as exc:
        if not _registry_has(package, core_method):
            raise HypesError(unknown) from None
        raise HypesError(
            f"building {section}.core_method {core_method!r} called sys.exit({exc.code!r}); "
            f"check hypes[{section!r}]['args']"
        ) from None
    except ModuleNotFoundError as exc:
        if exc.name == f"{package}.{core_method}":
            raise HypesError(unknown) from exc
        raise

