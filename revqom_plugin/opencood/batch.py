"""OpenCOOD batches on a device: which device (``--device``), moving batches there, and
mixed precision (``--half``)."""

from __future__ import annotations

import contextlib
import re
from collections.abc import Callable
from typing import ContextManager

import torch

from ..errors import UsageError

DEVICE_PATTERN = re.compile(r"^(cpu|cuda)(?::(\d+))?$")


def resolve_device(name: str = "") -> torch.device:
    """The device a tool's ``--device`` names, honoured exactly.

    Args:
        name: ``""`` (CUDA device 0 when CUDA is available, else the CPU), ``"cpu"``,
            ``"cuda"`` (the current CUDA device) or ``"cuda:N"``.

    Raises:
        UsageError: a malformed name, CUDA asked for on a machine without it, or an index
            beyond the visible CUDA devices. Nothing falls back to the CPU silently.
    """
    if not name:
        return torch.device("cuda:0" if torch.cuda.is_available() else "cpu")
    match = DEVICE_PATTERN.match(name.strip())
    if match is None:
        raise UsageError(f"--device {name!r}: expected cpu, cuda or cuda:N")
    kind, index = match.group(1), match.group(2)
    if kind == "cpu":
        if index is not None:
            raise UsageError(f"--device {name!r}: the CPU takes no index")
        return torch.device("cpu")
    if not torch.cuda.is_available():
        raise UsageError(f"--device {name}: CUDA is not available on this machine (torch {torch.__version__}, "
                         f"built {'with' if torch.backends.cuda.is_built() else 'without'} CUDA); use --device cpu")
    count = torch.cuda.device_count()
    if index is not None and int(index) >= count:
        raise UsageError(f"--device {name}: only {count} CUDA device(s) visible (cuda:0 .. cuda:{count - 1})")
    return torch.device("cuda", int(index) if index is not None else torch.cuda.current_device())


def to_device(batch: object, device: torch.device) -> object:
    """Move every tensor of a (nested) OpenCOOD batch to ``device``; other values stay as they are."""
    if isinstance(batch, torch.Tensor):
        return batch.to(device)
    if isinstance(batch, dict):
        return {k: to_device(v, device) for k, v in batch.items()}
    if isinstance(batch, list):
        return [to_device(v, device) for v in batch]
    return batch


def half_precision_dtype(device: torch.device) -> torch.dtype:
    """What ``--half`` computes in: float16 on CUDA (as OpenCOOD's ``--half``), bfloat16 on
    the CPU (the CPU's autocast type; float16 matmuls are slow or missing there)."""
    return torch.float16 if device.type == "cuda" else torch.bfloat16


def autocast_context(device: torch.device, enabled: bool) -> Callable[[], ContextManager]:
    """A factory of autocast contexts for forward passes (no-ops when not ``enabled``).

    The quantizer's nearest-code search and EMA update run in float32 inside (the codec
    turns autocast off there), so the codes do not depend on ``--half``.
    """
    if not enabled:
        return contextlib.nullcontext
    dtype = half_precision_dtype(device)
    return lambda: torch.autocast(device_type=device.type, dtype=dtype)


def gradient_scaler(device: torch.device, enabled: bool) -> torch.amp.GradScaler | None:
    """The loss scaler float16 training needs (CUDA with ``--half``); None otherwise
    (bfloat16 has float32's exponent range)."""
    if enabled and device.type == "cuda":
        return torch.amp.GradScaler("cuda")
    return None
