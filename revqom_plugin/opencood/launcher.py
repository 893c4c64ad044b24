"""`revqom-opencood`: run OpenCOOD's own tools (or a fork's) with the plug-in registered.

    revqom-opencood path/to/OpenCOOD/opencood/tools/train.py --hypes_yaml F [--model_dir D] [--half]
    revqom-opencood path/to/OpenCOOD/opencood/tools/inference.py --model_dir D --fusion_method intermediate
                    [--save_vis] [--save_npy] [--global_sort_detections]

The script runs unmodified, in this process, as ``__main__`` with the arguments given, so
its flags, logs, checkpoints and ``eval.yaml`` are OpenCOOD's. Before it starts,
:func:`register_plugin` applies the compatibility shims and replaces, in OpenCOOD's
``opencood.tools.train_utils``:

* ``create_model(hypes)`` by :func:`~revqom_plugin.opencood.builder.build_model` (which
  itself calls OpenCOOD's original ``create_model``): a hypes
  file with ``compression: revqom`` gets the codec (any other builds OpenCOOD's own
  model), with identity probes where raw features would be sent; a ``postprocess.gt_range``
  in the hypes becomes OpenCOOD's ``GT_RANGE`` (the range evaluation scores against);
* ``create_loss(hypes)`` by OpenCOOD's loss wrapped in
  :class:`~revqom_plugin.opencood.loss.ReVQomLoss` (adds the codec's losses, same
  ``logging`` call);

and wraps ``opencood.utils.eval_utils.eval_final_results``: after OpenCOOD has written its
``eval*.yaml``, the measured communication of the evaluated frames is added beside its
keys (``bits_per_pixel``, ``bytes_per_agent_frame``, ``raw_bytes_per_agent_frame``,
``compression_ratio``, ``transmitting_agent_frames``, ``codec``, ``K``, ``n_q``, ...).

Forks built on OpenCOOD's ``train_utils`` (HEAL, the Where2comm repository) work the same
way as long as their scripts call ``train_utils.create_model`` / ``create_loss`` through
the module and evaluate with ``eval_utils.eval_final_results``.
"""

from __future__ import annotations

import copy
import functools
import inspect
import runpy
import sys
import time
from pathlib import Path
from typing import Any

from torch import nn

from ..formats.yaml_files import load_yaml_file, save_yaml_file
from .builder import build_model
from .config import revqom_settings
from .inference import method_description, without_nan
from .loss import ReVQomLoss
from .meter import CommunicationMeter
from .shims import require_opencood
from .shims.common import is_ours, mark
from .slots import codec_slots, measuring_slots

USAGE = ("usage: revqom-opencood SCRIPT [ARGS ...]\n"
         "  runs an OpenCOOD tool (e.g. opencood/tools/train.py or inference.py) with the ReVQom plug-in registered")


class _Evaluation:
    """What the models built in this process measured in evaluation mode."""

    def __init__(self) -> None:
        self.meter = CommunicationMeter()
        self.description: dict[str, Any] = {}
        self.models: list[nn.Module] = []

    def watch(self, model: nn.Module, hypes: dict) -> None:
        """Measure every evaluation forward of ``model`` (the last model built is reported)."""
        self.meter = CommunicationMeter()
        self.description = method_description(hypes, revqom_settings(hypes))
        self.models = [model]
        model.register_forward_hook(self._after_forward)

    def _after_forward(self, module: nn.Module, inputs: tuple, output: Any) -> None:
        if not module.training:
            self.meter.add_frame([record for slot in measuring_slots(module) for record in slot.records])

    def keys(self) -> dict[str, Any]:
        """Our keys for ``eval.yaml``: the method and what it sent."""
        out: dict[str, Any] = {**self.description, **self.meter.summary()}
        slots = [slot for model in self.models for slot in codec_slots(model)]
        if slots:
            out.update(self.meter.code_summary([slot.wire.entropy_tables for slot in slots]))
        if out.get("codec") in {"none", "late"}:
            out.update(bits_per_pixel=0.0, bytes_per_agent_frame=0.0, compression_ratio=None)
        return out


EVALUATION = _Evaluation()


def _set_gt_range(hypes: dict) -> None:
    """An explicit ``postprocess.gt_range`` becomes OpenCOOD's ``GT_RANGE`` for this process."""
    explicit = (hypes.get("postprocess") or {}).get("gt_range")
    if explicit is not None:
        from opencood.data_utils import datasets

        datasets.GT_RANGE[:] = [float(v) for v in explicit]


def _plugin_create_model(original: Any) -> Any:
    @functools.wraps(original)  # __wrapped__: what build_model itself calls (stack.registry unwraps)
    def create_model(hypes: dict) -> nn.Module:
        """OpenCOOD's ``create_model`` with the plug-in: :func:`build_model` (probes included)."""
        _set_gt_range(hypes)
        model = build_model(copy.deepcopy(hypes), probe_raw=True)
        EVALUATION.watch(model, hypes)
        return model

    return mark(create_model)


def _plugin_create_loss(original: Any) -> Any:
    @functools.wraps(original)
    def create_loss(hypes: dict) -> nn.Module:
        return ReVQomLoss(original(hypes))

    return mark(create_loss)


def _plugin_eval_final_results(original: Any) -> Any:
    signature = inspect.signature(original)

    @functools.wraps(original)
    def eval_final_results(*args: Any, **kwargs: Any) -> Any:
        start = time.time()
        result = original(*args, **kwargs)
        save_path = signature.bind(*args, **kwargs).arguments.get("save_path")
        if save_path is not None:
            add_keys_to_eval_yaml(Path(save_path), EVALUATION.keys(), since=start)
        return result

    return mark(eval_final_results)


def add_keys_to_eval_yaml(folder: Path, keys: dict[str, Any], since: float) -> list[Path]:
    """Add ``keys`` (ours) after OpenCOOD's own in every ``eval*.yaml`` of ``folder``
    written at or after ``since`` (a ``time.time()``); OpenCOOD's keys win on a clash."""
    written = [p for p in sorted(folder.glob("eval*.yaml")) if p.stat().st_mtime >= since - 1.0]
    for path in written:
        theirs = load_yaml_file(path) or {}
        save_yaml_file(without_nan({**theirs, **{k: v for k, v in keys.items() if k not in theirs}}), path)
    return written


def register_plugin() -> None:
    """Install the plug-in into OpenCOOD's registries and evaluation (idempotent)."""
    require_opencood()
    from opencood.tools import train_utils
    from opencood.utils import eval_utils

    if not is_ours(train_utils.create_model):
        train_utils.create_model = _plugin_create_model(train_utils.create_model)
    if not is_ours(train_utils.create_loss):
        train_utils.create_loss = _plugin_create_loss(train_utils.create_loss)
    if not is_ours(eval_utils.eval_final_results):
        eval_utils.eval_final_results = _plugin_eval_final_results(eval_utils.eval_final_results)


def main(argv: list[str] | None = None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    if not args or args[0] in ("-h", "--help"):
        print(USAGE)
        return 0 if args else 2
    script = Path(args[0])
    if not script.is_file():
        print(f"revqom-opencood: error: no such script {script}", file=sys.stderr)
        return 2
    register_plugin()
    saved_argv, saved_path = sys.argv, list(sys.path)
    sys.argv = [str(script), *args[1:]]
    sys.path.insert(0, str(script.resolve().parent))
    try:
        runpy.run_path(str(script), run_name="__main__")
    except SystemExit as exit_:
        return int(exit_.code or 0) if isinstance(exit_.code, (int, type(None))) else 1
    finally:
        sys.argv, sys.path[:] = saved_argv, saved_path
    return 0


if __name__ == "__main__":
    sys.exit(main())
