"""Adapters for the differences between OpenCOOD's APIs (opencoodx 0.1.19 and OpenCOOD main).

One adapter per difference, each chosen by feature detection (a signature, a module, a
key), never by a version string:

* :mod:`.registry` - ``create_model`` / ``create_loss`` raise ``ValueError`` instead of ``exit(0)``;
* :mod:`.scheduler` - ``setup_lr_schedular`` with 2 or 3 arguments, ``cosineannealwarm`` for opencoodx;
* :mod:`.evaluation` - the ground-truth range the evaluation scores against.

Workarounds for an old library stack (not API differences) are the shims of
:mod:`revqom_plugin.opencood.shims`.
"""

from .evaluation import evaluation_gt_range
from .registry import create_opencood_loss, create_opencood_model
from .scheduler import WarmupCosineLR, setup_lr_scheduler

__all__ = ["WarmupCosineLR", "create_opencood_loss", "create_opencood_model", "evaluation_gt_range",
           "setup_lr_scheduler"]
