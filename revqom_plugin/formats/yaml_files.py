"""The one YAML reader of the package: safe loading with OpenCOOD's float rule, plain dumping.

OpenCOOD reads its hypes and per-frame files with PyYAML's full ``Loader`` plus an extra
float resolver (YAML 1.1 needs a dot in a float; OpenCOOD also takes ``1e-3``). Here the
same float rule sits on PyYAML's *safe* loader (libyaml's ``CSafeLoader`` when PyYAML has
it): no Python tags are constructed, nothing is evaluated, and files are closed. Every
YAML file the package reads (hypes, ``config.yaml``, the data sets' frame files, label
files) goes through :func:`load_yaml_file`.
"""

from __future__ import annotations

import os
import re
from typing import Any

import numpy as np
import yaml

#: OpenCOOD's float resolver (``opencood.hypes_yaml.yaml_utils.load_yaml``).
OPENCOOD_FLOAT = re.compile(r"""^(?:
     [-+]?(?:[0-9][0-9_]*)\.[0-9_]*(?:[eE][-+]?[0-9]+)?
    |[-+]?(?:[0-9][0-9_]*)(?:[eE][-+]?[0-9]+)
    |\.[0-9_]+(?:[eE][-+][0-9]+)?
    |[-+]?[0-9][0-9_]*(?::[0-5]?[0-9])+\.[0-9_]*
    |[-+]?\.(?:inf|Inf|INF)
    |\.(?:nan|NaN|NAN))$""", re.X)


class SafeOpenCOODLoader(getattr(yaml, "CSafeLoader", yaml.SafeLoader)):  # type: ignore[misc]
    """PyYAML's safe loader (libyaml's when available) with OpenCOOD's float rule."""


SafeOpenCOODLoader.add_implicit_resolver("tag:yaml.org,2002:float", OPENCOOD_FLOAT, list("-+0123456789."))


def load_yaml_file(path: str | os.PathLike) -> Any:
    """Parse one YAML file safely (see the module docstring).

    Raises:
        OSError: the file cannot be read.
        yaml.YAMLError: not valid YAML, or a Python tag (``!!python/object/apply`` ...),
            which the safe loader refuses instead of running its constructor.
    """
    with open(path, encoding="utf-8") as stream:
        return yaml.load(stream, Loader=SafeOpenCOODLoader)


def to_plain(value: Any) -> Any:
    """numpy scalars/arrays and tuples -> plain Python, so ``yaml.safe_dump`` can write them."""
    if isinstance(value, dict):
        return {str(k): to_plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [to_plain(v) for v in value]
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    return value


def save_yaml_file(value: Any, path: str | os.PathLike) -> None:
    """Write ``value`` as plain YAML (readable by :func:`load_yaml_file` and by OpenCOOD's loader)."""
    with open(path, "w", encoding="utf-8") as handle:
        yaml.safe_dump(to_plain(value), handle, sort_keys=False)
