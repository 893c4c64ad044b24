"""Our implementations of OpenCOOD-main models that opencoodx lacks, and the resolver.

Each module here has OpenCOOD main's module name, class name, hypes keys, batch keys and
output keys. :func:`register_missing_models` makes ``opencood.models.<name>`` resolve to
ours only where the installed OpenCOOD has no such module (or always, with ``force``),
so OpenCOOD's own ``create_model`` finds them and OpenCOOD main keeps its own.
"""

from __future__ import annotations

import importlib
import importlib.util
import os
import sys

# OpenCOOD model module name -> our module (relative to this package).
PROVIDED_MODELS: dict[str, str] = {
    "point_pillar_cobevt": "point_pillar_cobevt",
    "point_pillar_transformer": "point_pillar_transformer",
    "point_pillar_where2comm": "point_pillar_where2comm",
}

FORCE_ENV = "REVQOM_FORCE_OWN_MODELS"


def _installed_has(name: str) -> bool:
    module_name = f"opencood.models.{name}"
    existing = sys.modules.get(module_name)
    if existing is not None:
        return not getattr(existing, "__revqom_provided__", False)
    try:
        return importlib.util.find_spec(module_name) is not None
    except (ImportError, ValueError):
        return False


def resolve_model(name: str, force: bool | None = None) -> str:
    """Make ``opencood.models.<name>`` importable: the installed module, else ours.

    Args:
        name: ``model.core_method``.
        force: use ours even where OpenCOOD has the module (default: the environment
            variable ``REVQOM_FORCE_OWN_MODELS=1``), for testing.

    Returns:
        "installed", "revqom_plugin", or "unknown" (neither provides it; OpenCOOD's
        ``create_model`` will then report it).
    """
    if force is None:
        force = os.environ.get(FORCE_ENV, "") == "1"
    if name not in PROVIDED_MODELS:
        return "installed" if _installed_has(name) else "unknown"
    if not force and _installed_has(name):
        return "installed"
    import opencood.models

    module = importlib.import_module(f"{__name__}.{PROVIDED_MODELS[name]}")
    module.__revqom_provided__ = True
    sys.modules[f"opencood.models.{name}"] = module
    setattr(opencood.models, name, module)
    return "revqom_plugin"


def register_missing_models(force: bool | None = None) -> dict[str, str]:
    """:func:`resolve_model` for every model this package provides; {name: origin}."""
    return {name: resolve_model(name, force) for name in PROVIDED_MODELS}
