"""The one place for every workaround needed to run old OpenCOOD on today's stack.

OpenCOOD is installed either from its git source (``main``) or as the PyPI snapshot
``opencoodx==0.1.19`` (June 2022). Both install the top-level package ``opencood``.
:func:`apply_compat_shims` applies only the shims the installed package and environment
need; each one is detected by feature, never by version number, and lives in a module of
its own here that states its trigger and why (each has its tests in
``tests/test_shims.py``):

================================  ============================================================
``box_overlaps``                  :mod:`.box_overlaps`: numpy ``bbox_overlaps`` where the Cython
                                  extension is not compiled (opencoodx)
``matplotlib_cm_get_cmap``        :mod:`.matplotlib_get_cmap`: ``cm.get_cmap`` on matplotlib >= 3.9
                                  (opencoodx and main)
``numpy_aliases``                 :mod:`.numpy_aliases`: ``np.int``, ``np.Inf``, ... for the modules
                                  that use them (opencoodx)
``safe_yaml``                     :mod:`.safe_yaml`: the datasets' per-frame ``load_yaml`` on a
                                  safe, fast loader (opencoodx and main)
``rsu_ego_order``                 :mod:`.rsu_ego_order`: a roadside unit with a negative folder id
                                  is never the ego, as in main (opencoodx)
================================  ============================================================

Differences between the two OpenCOOD APIs that are not workarounds for an old stack
(the registry's ``exit(0)``, the scheduler's signature, the evaluation's ground-truth
range) are bridged by the adapters of :mod:`revqom_plugin.opencood.stack`.

Checked and left alone:

* spconv 2.3.8 voxelisation (``sp_voxel_preprocessor.py``) works on CPU as opencoodx
  calls it: ``Point2VoxelCPU3d(...).point_to_voxel(tv.from_numpy(points))`` returns a
  tuple whose ``.numpy()`` arrays are copies (no aliasing between agents), coordinates in
  (z, y, x) order, and float64 or non-contiguous inputs give identical results. (SECOND's
  spconv 1.x imports and CUDA-only sparse-conv backward are out of scope.)
* The shims live in this process only. DataLoader workers started by ``fork`` inherit
  them; under ``spawn``/``forkserver`` opencoodx's datasets cannot be used at all (their
  ``Point2VoxelCPU`` voxeliser cannot be pickled), shims or not.
* ``torch.load``'s ``weights_only=True`` default (torch >= 2.6) is fine for
  ``train_utils.load_saved_model``, which loads plain state dicts.
"""

from __future__ import annotations

import importlib.util
import threading
from collections.abc import Callable

from ...errors import require
from . import box_overlaps, matplotlib_get_cmap, numpy_aliases, rsu_ego_order, safe_yaml

__all__ = ["SHIMS", "apply_compat_shims", "require_opencood"]

#: name -> the shim's ``apply()`` (True when the shim is active), in the order they are applied
SHIMS: dict[str, Callable[[], bool]] = {
    "box_overlaps": box_overlaps.apply,
    "matplotlib_cm_get_cmap": matplotlib_get_cmap.apply,
    "numpy_aliases": numpy_aliases.apply,
    "safe_yaml": safe_yaml.apply,
    "rsu_ego_order": rsu_ego_order.apply,
}

_LOCK = threading.RLock()


def apply_compat_shims() -> list[str]:
    """Apply the shims the installed ``opencood`` needs; cheap, idempotent, thread-safe.

    Call it before importing ``opencood`` modules.

    Returns:
        The names of the shims applied by this call or already active, in the order of
        :data:`SHIMS`. Empty when ``opencood`` is not installed or needs nothing.
    """
    with _LOCK:
        if importlib.util.find_spec("opencood") is None:
            return []
        return [name for name, apply in SHIMS.items() if apply()]


def require_opencood() -> list[str]:
    """:func:`apply_compat_shims` for the tools that cannot run without OpenCOOD.

    Raises:
        MissingDependencyError: ``opencood`` is not installed, with the install step.
    """
    require("opencood")
    return apply_compat_shims()
