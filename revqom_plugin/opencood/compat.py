"""The one place for every workaround needed to run old OpenCOOD on today's stack.

OpenCOOD is installed either from its git source (``main``) or as the PyPI snapshot
``opencoodx==0.1.19`` (June 2022). Both install the top-level package ``opencood``.
:func:`apply_compat_shims` looks at the installed package and the environment and
applies only the shims that are needed; each one is detected by feature, never by
version number, so on OpenCOOD main with a compiled extension nothing of that kind is
touched. Call it before importing ``opencood`` modules; it is cheap and idempotent.

Shims (name returned by :func:`apply_compat_shims`, detection, why):

``box_overlaps``
    Detected when ``import opencood.utils.box_overlaps`` fails. opencoodx ships the
    Cython source ``opencood/utils/box_overlaps.pyx`` uncompiled, and
    ``opencood.data_utils.post_processor.voxel_postprocessor`` imports it, so the
    post-processor and every dataset fail to import. A pure-numpy module with the same
    ``bbox_overlaps`` (and ``bbox_intersections``) is registered in ``sys.modules``
    under that name; nothing is compiled into site-packages.
``matplotlib_cm_get_cmap``
    Detected when some ``opencood`` source calls ``cm.get_cmap`` and ``matplotlib.cm``
    has no ``get_cmap`` (removed in matplotlib 3.9).
    ``opencood.visualization.vis_utils`` calls it at import time and the
    post-processor imports vis_utils. ``matplotlib.cm.get_cmap`` is re-added (it adds a
    missing name and overrides nothing) with the old semantics: ``name=None`` means
    ``rcParams['image.cmap']``, a ``Colormap`` is returned as is, ``lut`` resamples,
    an unknown name raises ``ValueError``.
``numpy_aliases``
    Detected when numpy lacks aliases removed in numpy 1.24/2.0 (``np.int``,
    ``np.Inf``, ...) and an ``opencood`` source file uses them (opencoodx:
    ``np.int`` in ``models/sub_modules/base_bev_backbone.py`` and
    ``att_bev_backbone.py`` when an upsample stride is < 1, and in
    ``data_utils/pre_processor/bev_preprocessor.py`` (PIXOR); ``np.Inf`` in
    ``utils/pcd_utils.py::downsample_lidar_minimum``). numpy itself is NOT patched: the
    global ``np`` of each affected module is replaced by a proxy module that adds the
    missing aliases and delegates everything else to numpy. Modules already imported
    are patched at once; the others when they are first imported, by a
    ``sys.meta_path`` hook that patches them right after their code ran. (None of the
    uses runs at module import time, which is what makes post-exec patching enough.)
``safe_yaml``
    Detected when ``opencood.hypes_yaml.yaml_utils.load_yaml`` loads with PyYAML's full
    ``yaml.Loader`` (opencoodx and main). The datasets call it for every agent of every
    sample, on files that came with a data set: the full loader can build arbitrary
    Python objects from tags such as ``!!python/object/apply``, it is pure Python
    (140 ms for one 7 KB synthetic frame file against 14 ms with libyaml, measured on
    our 2 cores: about 0.85 s of CPU per training step of batch 2 with 3 agents), it
    never closes its file and it adds its float resolver to the global ``yaml.Loader``
    on every call (the resolver lists grow by one entry per call). The name
    ``load_yaml`` in the dataset modules (``opencood.data_utils.datasets.*``, which
    read only the per-frame files with it) is rebound to a function with the same
    signature and result on plain YAML: a safe loader (libyaml's ``CSafeLoader`` when
    PyYAML has it) with OpenCOOD's float resolver added once, the file closed, and a
    ``yaml_parser`` key looked up by name among ``yaml_utils``' ``load_*`` functions
    instead of ``eval``. A frame file with Python tags raises
    ``yaml.constructor.ConstructorError`` instead of running their constructors.
    ``yaml_utils.load_yaml`` itself, which OpenCOOD's own tools use on hypes and on the
    ``config.yaml`` its training writes (with numpy tags), is left as it is.

Checked and left alone:

* spconv 2.3.8 voxelisation (``sp_voxel_preprocessor.py``) works on CPU as opencoodx
  calls it: ``Point2VoxelCPU3d(...).point_to_voxel(tv.from_numpy(points))`` returns a
  tuple whose ``.numpy()`` arrays are copies (no aliasing between agents), coordinates
  in (z, y, x) order, and float64 or non-contiguous inputs give identical results. No
  shim. (SECOND's spconv 1.x imports and CUDA-only sparse-conv backward are out of
  scope.)
* API differences between opencoodx and main are bridged by the wrappers below, not
  by patching: ``create_model``/``create_loss`` call ``exit(0)`` on an unknown
  ``core_method``; ``setup_lr_schedular`` takes 2 or 3 arguments;
  ``eval_final_results`` takes 2 or 3 arguments.
* The shims live in this process only. DataLoader workers started by ``fork`` inherit
  them; under ``spawn``/``forkserver`` opencoodx's datasets cannot be used at all (their
  ``Point2VoxelCPU`` voxeliser cannot be pickled), shims or not.
* ``torch.load``'s ``weights_only=True`` default (torch >= 2.6) is fine for
  ``train_utils.load_saved_model``, which loads plain state dicts.

Evaluation range (not a stack shim, an OpenCOOD convention worked around here):
:func:`evaluation_gt_range`. At test time OpenCOOD's post-processor keeps ground truth
inside the module constant ``opencood.data_utils.datasets.GT_RANGE`` ([-140, -40, -3,
140, 40, 1] m, OPV2V's benchmark range), not inside the hypes' range, while
``EarlyFusionDataset`` filters with ``cav_lidar_range``. On any other grid (the
synthetic configs' +-48 m square) intermediate and late fusion would then be scored on
boxes the model cannot see, and differently from early fusion / no collaboration.
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.machinery
import importlib.util
import inspect
import math
import re
import sys
import threading
import types
import warnings
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:  # pragma: no cover
    import torch

__all__ = [
    "apply_compat_shims",
    "evaluation_gt_range",
    "create_opencood_loss",
    "create_opencood_model",
    "setup_lr_scheduler",
]

#: Attribute set on every object this module installs, so that re-runs recognise them.
_MARKER = "_revqom_compat_shim"

_BOX_OVERLAPS = "opencood.utils.box_overlaps"

_LOCK = threading.RLock()


# --------------------------------------------------------------------------------------
# public API
# --------------------------------------------------------------------------------------


def apply_compat_shims() -> list[str]:
    """Apply the shims the installed ``opencood`` needs; safe to call any number of times.

    Returns:
        The names of the shims applied by this call or already active, in a fixed order
        (a subset of ``["box_overlaps", "matplotlib_cm_get_cmap", "numpy_aliases", "safe_yaml"]``).
        Empty when ``opencood`` is not installed or needs nothing.
    """
    with _LOCK:
        if importlib.util.find_spec("opencood") is None:
            return []
        active = []
        if _shim_box_overlaps():
            active.append("box_overlaps")
        if _shim_matplotlib_get_cmap():
            active.append("matplotlib_cm_get_cmap")
        if _shim_numpy_aliases():
            active.append("numpy_aliases")
        if _shim_safe_yaml():
            active.append("safe_yaml")
        return active


@contextmanager
def evaluation_gt_range(hypes: Mapping[str, Any]) -> Iterator[list[float]]:
    """Within the block, OpenCOOD scores against ``postprocess.gt_range`` of ``hypes``
    (default ``preprocess.cav_lidar_range``; [x_min, y_min, z_min, x_max, y_max, z_max]
    in metres) instead of its hard-coded ``GT_RANGE``; restored afterwards.

    ``GT_RANGE`` is changed in place (the post-processor imports it on every call), so
    the hypes' range applies to every method alike. Yields the range used.
    """
    from opencood.data_utils import datasets

    post = hypes.get("postprocess", {})
    wanted = [float(v) for v in post.get("gt_range") or hypes["preprocess"]["cav_lidar_range"]]
    if len(wanted) != 6:
        raise ValueError(f"postprocess.gt_range must have 6 numbers, got {wanted}")
    with _LOCK:
        saved = list(datasets.GT_RANGE)
        datasets.GT_RANGE[:] = wanted
        try:
            yield wanted
        finally:
            datasets.GT_RANGE[:] = saved


def create_opencood_model(hypes: Mapping[str, Any]) -> torch.nn.Module:
    """Build ``hypes['model']`` with OpenCOOD's ``train_utils.create_model``.

    Raises:
        ValueError: naming ``model.core_method`` when OpenCOOD has no such model (where
            OpenCOOD itself would print a message and call ``exit(0)``, or fail with a
            bare ``ModuleNotFoundError``), or when the model's constructor calls
            ``sys.exit``.
    """
    apply_compat_shims()
    from opencood.tools import train_utils

    return _call_registry(train_utils.create_model, hypes, "model", "opencood.models")


def create_opencood_loss(hypes: Mapping[str, Any]) -> torch.nn.Module:
    """Build ``hypes['loss']`` with OpenCOOD's ``train_utils.create_loss``.

    Raises:
        ValueError: naming ``loss.core_method``, as :func:`create_opencood_model`.
    """
    apply_compat_shims()
    from opencood.tools import train_utils

    return _call_registry(train_utils.create_loss, hypes, "loss", "opencood.loss")


def setup_lr_scheduler(
    hypes: Mapping[str, Any], optimizer: torch.optim.Optimizer, n_iter_per_epoch: int
) -> Any:
    """Create the LR scheduler of ``hypes['lr_scheduler']`` with OpenCOOD's own code.

    OpenCOOD main's ``setup_lr_schedular(hypes, optimizer, n_iter_per_epoch)`` gets all
    three arguments; opencoodx's ``setup_lr_schedular(hypes, optimizer)`` gets two
    (chosen by inspecting the signature). opencoodx knows only ``step``, ``multistep``
    and (for any other name) ``ExponentialLR``. Main's ``cosineannealwarm`` (timm's
    cosine schedule with linear warm-up, stepped per iteration) is provided for it by
    :class:`WarmupCosineLR`; any other unknown name raises ``ValueError`` instead of
    silently becoming an exponential decay.

    Returns:
        The scheduler. Per-iteration schedulers have ``step_update(num_updates)``
        (as timm's); the training loop calls it every iteration and ``step()`` per epoch.
    """
    apply_compat_shims()
    from opencood.tools import train_utils

    fn = train_utils.setup_lr_schedular
    if _accepts_positional(fn, 3):
        return fn(hypes, optimizer, n_iter_per_epoch)
    config = hypes["lr_scheduler"]
    method = str(config["core_method"])
    if method == "cosineannealwarm":
        return WarmupCosineLR(
            optimizer,
            total_steps=int(config["epoches"]) * n_iter_per_epoch,
            warmup_steps=round(float(config["warmup_epoches"]) * n_iter_per_epoch),  # may be a fraction
            warmup_lr=float(config["warmup_lr"]),
            lr_min=float(config["lr_min"]),
        )
    if method not in ("step", "multistep") and not method.lower().startswith("exp"):
        raise ValueError(
            f"lr_scheduler.core_method {method!r} is not implemented by the installed "
            "OpenCOOD (opencoodx knows step, multistep and exponential, and this plug-in "
            "adds cosineannealwarm; anything else would silently become ExponentialLR)"
        )
    return fn(hypes, optimizer)


class WarmupCosineLR:
    """OpenCOOD main's ``cosineannealwarm`` for an OpenCOOD that lacks it (opencoodx).

    Same schedule as main's timm ``CosineLRScheduler(t_initial=total_steps,
    lr_min=lr_min, warmup_lr_init=warmup_lr, warmup_t=warmup_steps, t_in_epochs=False)``,
    per iteration ``t``: ``warmup_lr + t (lr - warmup_lr) / warmup_steps`` while
    ``t < warmup_steps``, then ``lr_min + (lr - lr_min) (1 + cos(pi t / total_steps)) / 2``
    (``lr_min`` after ``total_steps``).
    """

    def __init__(self, optimizer: torch.optim.Optimizer, total_steps: int, warmup_steps: int,
                 warmup_lr: float, lr_min: float) -> None:
        if total_steps < 1 or warmup_steps < 0:
            raise ValueError(f"cosineannealwarm needs total_steps >= 1 and warmup_steps >= 0, "
                             f"got {total_steps}, {warmup_steps}")
        self.optimizer = optimizer
        self.total_steps = total_steps
        self.warmup_steps = warmup_steps
        self.warmup_lr = warmup_lr
        self.lr_min = lr_min
        self.base_lrs = [group["lr"] for group in optimizer.param_groups]
        self.num_updates = 0
        self.step_update(0)

    def lr_at(self, t: int, base_lr: float) -> float:
        """Learning rate after ``t`` iterations for a group whose configured rate is ``base_lr``."""
        if t < self.warmup_steps:
            return self.warmup_lr + t * (base_lr - self.warmup_lr) / self.warmup_steps
        if t >= self.total_steps:
            return self.lr_min
        return self.lr_min + 0.5 * (base_lr - self.lr_min) * (1 + math.cos(math.pi * t / self.total_steps))

    def step_update(self, num_updates: int) -> None:
        """Set every group's rate for iteration ``num_updates``."""
        self.num_updates = num_updates
        for group, base_lr in zip(self.optimizer.param_groups, self.base_lrs):
            group["lr"] = self.lr_at(num_updates, base_lr)

    def step(self, epoch: int | None = None) -> None:
        """Per-epoch call of the training loop: nothing to do for a per-iteration schedule."""

    def state_dict(self) -> dict[str, Any]:
        return {"num_updates": self.num_updates, "base_lrs": list(self.base_lrs)}

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        self.base_lrs = [float(v) for v in state["base_lrs"]]
        self.step_update(int(state["num_updates"]))


def _accepts_positional(fn: Callable[..., Any], n: int) -> bool:
    """Whether ``fn`` can be called with ``n`` positional arguments."""
    try:
        params = inspect.signature(fn).parameters.values()
    except (TypeError, ValueError):  # pragma: no cover - builtins without signature
        return False
    count = 0
    for p in params:
        if p.kind is inspect.Parameter.VAR_POSITIONAL:
            return True
        if p.kind in (inspect.Parameter.POSITIONAL_ONLY, inspect.Parameter.POSITIONAL_OR_KEYWORD):
            count += 1
    return count >= n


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
            raise ValueError(unknown) from None
        raise ValueError(
            f"building {section}.core_method {core_method!r} called sys.exit({exc.code!r}); "
            f"check hypes[{section!r}]['args']"
        ) from None
    except ModuleNotFoundError as exc:
        if exc.name == f"{package}.{core_method}":
            raise ValueError(unknown) from exc
        raise


# --------------------------------------------------------------------------------------
# shim 1: box_overlaps
# --------------------------------------------------------------------------------------


def _check_boxes(boxes: Any, query_boxes: Any) -> tuple[np.ndarray, np.ndarray]:
    """Argument checks of the Cython signature ``np.ndarray[float32, ndim=2]`` (x2).

    Returns the first four columns of each. Like the bounds-checked Cython loops, fewer
    than four columns is an ``IndexError`` only for an array that is actually read
    (``query_boxes`` when K > 0, ``boxes`` when N > 0 and K > 0).
    """
    for arr, argname in ((boxes, "boxes"), (query_boxes, "query_boxes")):
        if not isinstance(arr, np.ndarray):
            raise TypeError(f"Argument '{argname}' has incorrect type "
                            f"(expected numpy.ndarray, got {type(arr).__name__})")
        if arr.ndim != 2:
            raise ValueError(f"Buffer has wrong number of dimensions (expected 2, got {arr.ndim})")
        if arr.dtype != np.float32:
            raise ValueError(f"Buffer dtype mismatch, expected 'DTYPE_t' but got '{arr.dtype}'")
    n, k = boxes.shape[0], query_boxes.shape[0]
    if (k > 0 and query_boxes.shape[1] < 4) or (n > 0 and k > 0 and boxes.shape[1] < 4):
        raise IndexError("Out of bounds on buffer access (axis 1)")
    return boxes[:, :4], query_boxes[:, :4]


def _plus_one(diff: np.ndarray) -> np.ndarray:
    """``diff + 1`` as the Cython-3 C code computes it: float32 difference, double sum."""
    return diff.astype(np.float64) + 1.0


def _areas(b: np.ndarray) -> np.ndarray:
    """Box areas ``(x2 - x1 + 1) * (y2 - y1 + 1)`` in double (not yet rounded)."""
    return _plus_one(b[:, 2] - b[:, 0]) * _plus_one(b[:, 3] - b[:, 1])


def _intersections(b: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pairs (n, k) with intersection width and height > 0, and their ``iw * ih`` (float32).

    ``iw``/``ih`` use the +1 (inclusive pixel) convention and are rounded to float32 as
    the C code stores them. Heights are computed only where the width is positive.
    """
    iw = _plus_one(np.minimum(b[:, None, 2], q[None, :, 2])
                   - np.maximum(b[:, None, 0], q[None, :, 0])).astype(np.float32)
    n_idx, k_idx = np.nonzero(iw > 0)
    iw = iw[n_idx, k_idx]
    ih = _plus_one(np.minimum(b[n_idx, 3], q[k_idx, 3])
                   - np.maximum(b[n_idx, 1], q[k_idx, 1])).astype(np.float32)
    keep = ih > 0
    return n_idx[keep], k_idx[keep], iw[keep] * ih[keep]


def _bbox_overlaps(boxes: np.ndarray, query_boxes: np.ndarray) -> np.ndarray:
    """Axis-aligned IoU of ``boxes`` [N, 4] and ``query_boxes`` [K, 4] (x1, y1, x2, y2).

    Same semantics as opencoodx's ``box_overlaps.pyx`` (Fast R-CNN's) compiled with
    Cython 3: both inputs must be 2-D float32 ndarrays (else the same ``TypeError`` /
    ``ValueError`` as the Cython buffer checks; extra columns are ignored), widths and
    heights count ``x2 - x1 + 1`` (inclusive pixel convention), a pair whose
    intersection width or height is ``<= 0`` gets 0, the result is float32 [N, K], and a
    zero union raises ``ZeroDivisionError``. Rounding follows the generated C code
    (``+ 1`` is a double literal there; ``iw``, ``ih``, areas and the union are stored
    as float32, ``iw * ih`` is float32): results are bit-identical to the compiled
    extension except for NaN inputs.
    """
    b, q = _check_boxes(boxes, query_boxes)
    overlaps = np.zeros((b.shape[0], q.shape[0]), dtype=np.float32)
    if overlaps.size == 0:
        return overlaps
    n_idx, k_idx, inter = _intersections(b, q)
    query_area = _areas(q).astype(np.float32)
    union = ((_areas(b)[n_idx] + query_area[k_idx].astype(np.float64))
             - inter.astype(np.float64)).astype(np.float32)
    if np.any(union == 0):
        raise ZeroDivisionError("float division")
    overlaps[n_idx, k_idx] = inter / union
    return overlaps


def _bbox_intersections(boxes: np.ndarray, query_boxes: np.ndarray) -> np.ndarray:
    """Intersection area over each query box's area, [N, K] float32 (the .pyx's other function)."""
    b, q = _check_boxes(boxes, query_boxes)
    out = np.zeros((b.shape[0], q.shape[0]), dtype=np.float32)
    if out.size == 0:
        return out
    n_idx, k_idx, inter = _intersections(b, q)
    query_area = _areas(q).astype(np.float32)[k_idx]
    if np.any(query_area == 0):
        raise ZeroDivisionError("float division")
    out[n_idx, k_idx] = inter / query_area
    return out


for _fn in (_bbox_overlaps, _bbox_intersections):
    setattr(_fn, _MARKER, True)
_bbox_overlaps.__name__ = _bbox_overlaps.__qualname__ = "bbox_overlaps"
_bbox_intersections.__name__ = _bbox_intersections.__qualname__ = "bbox_intersections"


def _shim_box_overlaps() -> bool:
    existing = sys.modules.get(_BOX_OVERLAPS)
    if existing is not None:
        return bool(getattr(existing, _MARKER, False))
    try:
        importlib.import_module(_BOX_OVERLAPS)
        return False  # a compiled extension (OpenCOOD main after build_ext)
    except ImportError:
        pass
    try:
        parent = importlib.import_module("opencood.utils")
    except ImportError:
        return False  # no opencood.utils: nothing imports box_overlaps
    module = types.ModuleType(
        _BOX_OVERLAPS,
        "numpy stand-in for opencood/utils/box_overlaps.pyx, registered by "
        "revqom_plugin.opencood.compat (the .pyx ships uncompiled).",
    )
    module.__spec__ = importlib.machinery.ModuleSpec(_BOX_OVERLAPS, None, origin=__name__)
    module.bbox_overlaps = _bbox_overlaps
    module.bbox_intersections = _bbox_intersections
    setattr(module, _MARKER, True)
    sys.modules[_BOX_OVERLAPS] = module
    parent.box_overlaps = module
    return True


# --------------------------------------------------------------------------------------
# opencood source scan (feature detection for shims 2 and 3)
# --------------------------------------------------------------------------------------

_SOURCES: dict[tuple[str, ...], dict[str, str]] = {}


def _opencood_sources() -> dict[str, str]:
    """``{module name: source text}`` of every ``.py`` file of the installed opencood."""
    spec = importlib.util.find_spec("opencood")
    roots = tuple(spec.submodule_search_locations or ()) if spec is not None else ()
    if roots not in _SOURCES:
        sources = {}
        for root in roots:
            for path in sorted(Path(root).rglob("*.py")):
                parts = list(path.relative_to(root).with_suffix("").parts)
                if parts[-1] == "__init__":
                    parts.pop()
                if not all(p.isidentifier() for p in parts):
                    continue
                try:
                    text = path.read_text(encoding="utf-8", errors="replace")
                except OSError:
                    continue
                sources[".".join(["opencood", *parts])] = text
        _SOURCES[roots] = sources
    return _SOURCES[roots]


# --------------------------------------------------------------------------------------
# shim 2: matplotlib.cm.get_cmap
# --------------------------------------------------------------------------------------


def _get_cmap(name: Any = None, lut: int | None = None) -> Any:
    """matplotlib < 3.9 ``cm.get_cmap(name=None, lut=None)`` on today's matplotlib."""
    import matplotlib
    from matplotlib import colors

    if name is None:
        name = matplotlib.rcParams["image.cmap"]
    if isinstance(name, colors.Colormap):
        return name
    if name not in matplotlib.colormaps:
        raise ValueError(f"{name!r} is not a valid value for name; supported values are "
                         f"{', '.join(map(repr, sorted(matplotlib.colormaps)))}")
    cmap = matplotlib.colormaps[name]
    return cmap if lut is None else cmap.resampled(lut)


setattr(_get_cmap, _MARKER, True)
_get_cmap.__name__ = _get_cmap.__qualname__ = "get_cmap"


def _shim_matplotlib_get_cmap() -> bool:
    if not any(re.search(r"\bcm\.get_cmap\b", text) for text in _opencood_sources().values()):
        return False
    if importlib.util.find_spec("matplotlib") is None:
        return False
    import matplotlib.cm

    existing = getattr(matplotlib.cm, "get_cmap", None)
    if existing is not None:
        return bool(getattr(existing, _MARKER, False))
    matplotlib.cm.get_cmap = _get_cmap
    return True


# --------------------------------------------------------------------------------------
# shim 3: numpy aliases, per module
# --------------------------------------------------------------------------------------

#: Aliases removed in numpy 1.24 (np.int, ...) and 2.0 (np.Inf, ...), with their values.
_REMOVED_NUMPY_ALIASES: dict[str, Callable[[], Any]] = {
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
                         + " (revqom_plugin.opencood.compat)")
        self.__dict__.update(aliases)
        self.__dict__["__wrapped__"] = np
        self.__dict__[_MARKER] = True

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
            if getattr(finder, _MARKER, False):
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


setattr(_PostImportPatcher, _MARKER, True)


def _shim_numpy_aliases() -> bool:
    global _PROXY
    missing = [name for name in _REMOVED_NUMPY_ALIASES if not _numpy_has(name)]
    if not missing:
        return False
    pattern = re.compile(r"\b(np|numpy)\.(" + "|".join(map(re.escape, missing)) + r")\b")
    targets: dict[str, set[str]] = {}
    for module_name, text in _opencood_sources().items():
        for match in pattern.finditer(text):
            targets.setdefault(module_name, set()).add(match.group(1))
    if not targets:
        return False
    if _PROXY is None:
        _PROXY = _NumpyAliasProxy({name: _REMOVED_NUMPY_ALIASES[name]() for name in missing})
    for module_name, names in targets.items():
        _NUMPY_TARGETS[module_name] = frozenset(names)
    if not any(getattr(f, _MARKER, False) for f in sys.meta_path):
        sys.meta_path.insert(0, _PostImportPatcher())
    for module_name in targets:
        module = sys.modules.get(module_name)
        if module is not None:
            _patch_numpy_globals(module)
    return True


# --------------------------------------------------------------------------------------
# shim 4: a safe, fast load_yaml
# --------------------------------------------------------------------------------------

#: OpenCOOD's float resolver (YAML 1.1 needs a dot in a float; it also takes ``1e-3``).
_OPENCOOD_FLOAT = re.compile(r"""^(?:
     [-+]?(?:[0-9][0-9_]*)\.[0-9_]*(?:[eE][-+]?[0-9]+)?
    |[-+]?(?:[0-9][0-9_]*)(?:[eE][-+]?[0-9]+)
    |\.[0-9_]+(?:[eE][-+][0-9]+)?
    |[-+]?[0-9][0-9_]*(?::[0-5]?[0-9])+\.[0-9_]*
    |[-+]?\.(?:inf|Inf|INF)
    |\.(?:nan|NaN|NAN))$""", re.X)

_SAFE_YAML_LOADER: Any = None
#: the package whose modules read the data set's per-frame yaml files
_DATASETS = "opencood.data_utils.datasets"


def _safe_yaml_loader() -> Any:
    """A safe PyYAML loader class (libyaml's when available) with OpenCOOD's float resolver."""
    global _SAFE_YAML_LOADER
    if _SAFE_YAML_LOADER is None:
        import yaml

        base = getattr(yaml, "CSafeLoader", yaml.SafeLoader)
        loader = type("OpenCOODSafeLoader", (base,), {})
        loader.add_implicit_resolver("tag:yaml.org,2002:float", _OPENCOOD_FLOAT, list("-+0123456789."))
        _SAFE_YAML_LOADER = loader
    return _SAFE_YAML_LOADER


def _safe_load_yaml(file: str, opt: Any = None) -> Any:
    """OpenCOOD's ``load_yaml(file, opt=None)`` on a safe loader (see ``safe_yaml``)."""
    import yaml
    from opencood.hypes_yaml import yaml_utils

    if opt and getattr(opt, "model_dir", None):
        file = str(Path(opt.model_dir) / "config.yaml")
    with open(file) as stream:
        param = yaml.load(stream, Loader=_safe_yaml_loader())
    if isinstance(param, dict) and "yaml_parser" in param:
        name = str(param["yaml_parser"])
        parser = getattr(yaml_utils, name, None) if name.startswith("load_") else None
        if not callable(parser):
            raise ValueError(f"{file}: yaml_parser {name!r} is not a load_* function of "
                             "opencood.hypes_yaml.yaml_utils")
        param = parser(param)
    return param


setattr(_safe_load_yaml, _MARKER, True)


def _shim_safe_yaml() -> bool:
    from opencood.hypes_yaml import yaml_utils

    original = yaml_utils.load_yaml
    try:
        source = inspect.getsource(original)
    except (OSError, TypeError):
        return False
    if not re.search(r"\byaml\.Loader\b", source):
        return False
    importlib.import_module(_DATASETS)
    for name, module in list(sys.modules.items()):
        if (name == _DATASETS or name.startswith(_DATASETS + ".")) and getattr(module, "load_yaml", None) is original:
            module.load_yaml = _safe_load_yaml
    return True
