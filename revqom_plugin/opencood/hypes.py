"""Reading and writing OpenCOOD hypes files safely.

OpenCOOD's ``load_yaml`` uses PyYAML's full ``Loader`` (which can build arbitrary Python
objects) and ``eval``s the ``yaml_parser`` entry. Here the file is read with the package's
one safe reader (:func:`revqom_plugin.formats.yaml_files.load_yaml_file`: OpenCOOD's float
rule, so ``1e-3`` is a float), and ``yaml_parser`` must name one of the ``load_*_params``
functions of OpenCOOD's ``yaml_utils``.
"""

from __future__ import annotations

import os
from typing import Any

import yaml

from ..errors import UserError
from ..formats.yaml_files import load_yaml_file, save_yaml_file


class HypesError(UserError, ValueError):
    """A hypes file cannot be read or names an unknown parser."""


def run_yaml_parser(params: Any, source: str | os.PathLike) -> Any:
    """Apply the ``yaml_parser`` named in ``params`` (computes anchor sizes, grid, ...), looked
    up by name among OpenCOOD's ``yaml_utils.load_*`` functions instead of ``eval``.

    Raises:
        HypesError: the name is not a ``load_*`` function of ``yaml_utils``.
    """
    if not isinstance(params, dict) or "yaml_parser" not in params:
        return params
    from opencood.hypes_yaml import yaml_utils

    name = str(params["yaml_parser"])
    parser = getattr(yaml_utils, name, None) if name.startswith("load_") else None
    if not callable(parser):
        raise HypesError(f"{source}: yaml_parser {name!r} is not a load_* function of OpenCOOD's yaml_utils")
    return parser(params)


def load_hypes(path: str | os.PathLike) -> dict[str, Any]:
    """Load a hypes yaml and run its ``yaml_parser``.

    Raises:
        HypesError: unreadable, not YAML, not a mapping, or an unknown ``yaml_parser``.
    """
    try:
        hypes = load_yaml_file(path)
    except (OSError, yaml.YAMLError) as error:
        raise HypesError(f"cannot read hypes file {path}: {error}") from error
    if not isinstance(hypes, dict):
        raise HypesError(f"hypes file {path} does not hold a mapping")
    return run_yaml_parser(hypes, path)


def save_hypes(hypes: dict[str, Any], path: str | os.PathLike) -> None:
    """Write a hypes dict as plain YAML (readable by both this loader and OpenCOOD's)."""
    save_yaml_file(hypes, path)
