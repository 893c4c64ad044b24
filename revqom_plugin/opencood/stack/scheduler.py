"""OpenCOOD's learning-rate schedulers on either API (chosen by the signature, not a version).

OpenCOOD main's ``setup_lr_schedular(hypes, optimizer, n_iter_per_epoch)`` takes three
arguments; opencoodx's ``setup_lr_schedular(hypes, optimizer)`` two and knows only
``step``, ``multistep`` and (for any other name) ``ExponentialLR``. Main's
``cosineannealwarm`` is provided for opencoodx by :class:`WarmupCosineLR`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import torch

from ..hypes import HypesError
from ..shims import apply_compat_shims
from .signatures import accepts_positional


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
    if accepts_positional(fn, 3):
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
        raise HypesError(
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
