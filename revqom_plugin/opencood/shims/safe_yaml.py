"""Shim ``safe_yaml``: the datasets read their per-frame yaml files with a safe, fast loader.

Trigger: ``opencood.hypes_yaml.yaml_utils.load_yaml`` loads with PyYAML's full
``yaml.Loader`` (opencoodx and main). The datasets call it for every agent of every
sample, on files that came with a data set: the full loader can build arbitrary Python
objects from tags such as ``!!python/object/apply``, it is pure Python (140 ms for one
7 KB synthetic frame file against 14 ms with libyaml, measured on our 2 cores: about
0.85 s of CPU per training step of batch 2 with 3 agents), it never closes its file and
it adds its float resolver to the global ``yaml.Loader`` on every call (the resolver
lists grow by one entry per call). The name ``load_yaml`` in the dataset modules
(``opencood.data_utils.datasets.*``, which read only the per-frame files with it) is
rebound to :func:`safe_load_yaml`, with the same signature and result on plain YAML: the
package's one safe reader (:mod:`revqom_plugin.formats.yaml_files`) and a ``yaml_parser``
key looked up by name (:func:`~revqom_plugin.opencood.hypes.run_yaml_parser`) instead of
``eval``. A frame file with Python tags raises ``yaml.constructor.ConstructorError``
instead of running their constructors. ``yaml_utils.load_yaml`` itself, which OpenCOOD's
own tools use on hypes and on the ``config.yaml`` its training writes (with numpy tags),
is left as it is.
"""

from __future__ import annotations

import importlib
import inspect
import re
import sys
from pathlib import Path
from typing import Any

from ...formats.yaml_files import load_yaml_file
from ..hypes import run_yaml_parser
from .common import mark

#: the package whose modules read the data set's per-frame yaml files
DATASETS = "opencood.data_utils.datasets"


def safe_load_yaml(file: str, opt: Any = None) -> Any:
    """OpenCOOD's ``load_yaml(file, opt=None)`` on the safe loader (``opt.model_dir`` reads its config.yaml)."""
    if opt and getattr(opt, "model_dir", None):
        file = str(Path(opt.model_dir) / "config.yaml")
    return run_yaml_parser(load_yaml_file(file), file)


mark(safe_load_yaml)


def apply() -> bool:
    """Rebind ``load_yaml`` in OpenCOOD's dataset modules when it uses the full loader; True when active."""
    from opencood.hypes_yaml import yaml_utils

    original = yaml_utils.load_yaml
    try:
        source = inspect.getsource(original)
    except (OSError, TypeError):
        return False
    if not re.search(r"\byaml\.Loader\b", source):
        return False
    importlib.import_module(DATASETS)
    for name, module in list(sys.modules.items()):
        if (name == DATASETS or name.startswith(DATASETS + ".")) and getattr(module, "load_yaml", None) is original:
            module.load_yaml = safe_load_yaml
    return True
