"""Reading and writing OpenCOOD hypes files safely.

OpenCOOD's ``load_yaml`` uses PyYAML's full ``Loader`` (which can build arbitrary Python
objects) and ``eval``s the ``yaml_parser`` entry. Here the file is read with a safe
loader (plus OpenCOOD's float rule, so ``1e-3`` is a float), and ``yaml_parser`` must
name one of the ``load_*_params`` functions of OpenCOOD's ``yaml_utils``.
"""

from __future__ import annotations

import os
import re
from typing import Any

import numpy as np
import yaml


class HypesError(ValueError):
    """A hypes file cannot be read or names an unknown parser."""


class _HypesLoader(yaml.SafeLoader):
    """SafeLoader that also reads ``1e-3`` and ``.5`` as floats, as OpenCOOD's loader does."""


_HypesLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(
        r"""^(?:[-+]?(?:[0-9][0-9_]*)\.[0-9_]*(?:[eE][-+]?[0-9]+)?
        |[-+]?(?:[0-9][0-9_]*)(?:[eE][-+]?[0-9]+)
        |\.[0-9_]+(?:[eE][-+][0-9]+)?
        |[-+]?\.(?:inf|Inf|INF)
        |\.(?:nan|NaN|NAN))$""",
        re.X,
    ),
    list("-+0123456789."),
)


def load_hypes(path: str | os.PathLike) -> dict[str, Any]:
    """Load a hypes yaml and run its ``yaml_parser`` (computes anchor sizes, grid, ...)."""
    from opencood.hypes_yaml import yaml_utils

    try:
        with open(path) as handle:
            hypes = yaml.load(handle, Loader=_HypesLoader)
    except (OSError, yaml.YAMLError) as error:
        raise HypesError(f"cannot read hypes file {path}: {error}") from error
    if not isinstance(hypes, dict):
        raise HypesError(f"hypes file {path} does not hold a mapping")
    parser_name = hypes.get("yaml_parser")
    if parser_name is not None:
        parser = getattr(yaml_utils, str(parser_name), None)
        if not (str(parser_name).startswith("load_") and callable(parser)):
            raise HypesError(f"{path}: yaml_parser {parser_name!r} is not a load_* function of OpenCOOD's yaml_utils")
        hypes = parser(hypes)
    return hypes


def to_plain(value: Any) -> Any:
    """numpy scalars/arrays and tuples -> plain Python, so yaml.safe_dump can write them."""
    if isinstance(value, dict):
        return {str(k): to_plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [to_plain(v) for v in value]
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    return value


def save_hypes(hypes: dict[str, Any], path: str | os.PathLike) -> None:
    """Write a hypes dict as plain YAML (readable by both this loader and OpenCOOD's)."""
    with open(path, "w") as handle:
        yaml.safe_dump(to_plain(hypes), handle, sort_keys=False)
