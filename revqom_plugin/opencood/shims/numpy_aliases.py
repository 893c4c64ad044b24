"""Shim ``numpy_aliases``: numpy's removed aliases (``np.int``, ``np.Inf``, ...) for the modules that use them.

Trigger: numpy lacks aliases removed in numpy 1.24/2.0 and an ``opencood`` source file
uses them (opencoodx: ``np.int`` in ``models/sub_modules/base_bev_backbone.py`` and
``att_bev_backbone.py`` when an upsample stride is < 1, and in
``data_utils/pre_processor/bev_preprocessor.py`` (PIXOR); ``np.Inf`` in
``utils/pcd_utils.py::downsample_lidar_minimum``). numpy itself is NOT patched: the global
``np`` of each affected module is replaced by a proxy module that adds the missing
aliases and delegates everything else to numpy. Modules already imported are patched at
once; the others when they are first imported, by a ``sys.meta_path`` hook that patches
them right after their code ran. (None of the uses runs at module import time, which is
what makes post-exec patching enough.)
"""

from __future__ import annotations

import importlib.abc
import importlib.machinery
import math
import re
import sys
import types
import warnings
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from .common import MARKER, is_ours, mark, opencood_sources

#: Aliases removed in numpy 1.24 (np.int, ...) and 2.0 (np.Inf, ...), with their values.
REMOVED_NUMPY_ALIASES: dict[str, Callable[[], Any]] = {
    "int": lambda: int, "float": lambda: float, "bool": lambda: bool,
    "object": lambda: object, "str": lambda: str, "complex": lambda: complex,
    "long": lambda: int, "unicode": lambda: str,
    "Inf": lambda: math.inf, "Infinity": lambda: math.inf, "infty": lambda: math.inf,
    "PINF": lambda: math.inf, "NINF": lambda: -math.inf, "NaN": lambda: math.nan,
    "float_": lambda: np.float64, "complex_": lambda: np.complex128,
    "unicode_": lambda: np.str_, "string_": lambda: np.bytes_,
}


def _numpy_has(name: str) -> bool:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return hasattr(np, name)


class _NumpyAliasProxy(types.ModuleType):
    """A stand-in for ``numpy`` in one module's globals: numpy plus removed aliases."""

    def __init__(self, aliases: Mapping[str, Any]) -> None:
        super().__init__("numpy", "numpy, plus the removed aliases " + ", ".join(sorted(aliases))
                         + " (revqom_plugin.opencood.shims.numpy_aliases)")
        self.__dict__.update(aliases)
        self.__dict__["__wrapped__"] = np
        self.__dict__[MARKER] = True

    def __getattr__(self, name: str) -> Any:  # only called for names not set above
        return getattr(np, name)

    def __dir__(self) -> list[str]:
        return sorted(set(dir(np)) | set(self.__dict__))

    def __repr__(self) -> str:
        return f"<numpy alias proxy for {np!r}>"


_PROXY: _NumpyAliasProxy | None = None
#: module name -> global names bound to numpy there that must become the proxy
_NUMPY_TARGETS: dict[str, frozenset[str]] = {}


def _patch_numpy_globals(module: types.ModuleType) -> None:
    names = _NUMPY_TARGETS.get(module.__name__, frozenset())
    for name in names:
        if module.__dict__.get(name) is np and _PROXY is not None:
            module.__dict__[name] = _PROXY


class _PatchingLoader(importlib.abc.Loader):
    """Delegates to the real loader and patches the module right after it executed."""

    def __init__(self, loader: Any, hook: Callable[[types.ModuleType], None]) -> None:
        self._loader = loader
        self._hook = hook

    def create_module(self, spec: importlib.machinery.ModuleSpec) -> types.ModuleType | None:
        create = getattr(self._loader, "create_module", None)
        return create(spec) if create is not None else None

    def exec_module(self, module: types.ModuleType) -> None:
        self._loader.exec_module(module)
        self._hook(module)

    def __getattr__(self, name: str) -> Any:  # get_source, get_code, ... for inspect
        return getattr(self._loader, name)


class _PostImportPatcher(importlib.abc.MetaPathFinder):
    """``sys.meta_path`` hook: finds target modules with the other finders, wraps loaders."""

    def find_spec(self, fullname: str, path: Any, target: Any = None) -> Any:
        if fullname not in _NUMPY_TARGETS:
            return None
        for finder in sys.meta_path:
            if is_ours(finder):
                continue
            find = getattr(finder, "find_spec", None)
            if find is None:
                continue
            spec = find(fullname, path, target)
            if spec is not None:
                if spec.loader is not None and hasattr(spec.loader, "exec_module"):
                    spec.loader = _PatchingLoader(spec.loader, _patch_numpy_globals)
                return spec
        return None


mark(_PostImportPatcher)


def apply() -> bool:
    """Give the OpenCOOD modules that use removed numpy aliases a numpy with them; True when active."""
    global _PROXY
    missing = [name for name in REMOVED_NUMPY_ALIASES if not _numpy_has(name)]
    if not missing:
        return False
    pattern = re.compile(r"\b(np|numpy)\.(" + "|".join(map(re.escape, missing)) + r")\b")
    targets: dict[str, set[str]] = {}
    for module_name, text in opencood_sources().items():
        for match in pattern.finditer(text):
            targets.setdefault(module_name, set()).add(match.group(1))
    if not targets:
        return False
    if _PROXY is None:
        _PROXY = _NumpyAliasProxy({name: REMOVED_NUMPY_ALIASES[name]() for name in missing})
    for module_name, names in targets.items():
        _NUMPY_TARGETS[module_name] = frozenset(names)
    if not any(is_ours(f) for f in sys.meta_path):
        sys.meta_path.insert(0, _PostImportPatcher())
    for module_name in targets:
        module = sys.modules.get(module_name)
        if module is not None:
            _patch_numpy_globals(module)
    return True
