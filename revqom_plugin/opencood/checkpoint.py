"""Checkpoints: OpenCOOD-compatible ``net_epochN.pth`` files, loaded safely and strictly."""

from __future__ import annotations

import glob
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from torch import nn

from ..errors import UserError
from .run_dir import atomic_write

CHECKPOINT_PATTERN = re.compile(r"net_epoch(\d+)\.pth$")
TRAIN_STATE_NAME = "train_state_epoch{epoch}.pth"
#: the best-validation model, named as HEAL names it
BESTVAL_NAME = "net_epoch_bestval_at{epoch}.pth"
BESTVAL_PATTERN = re.compile(r"net_epoch_bestval_at(\d+)\.pth$")
#: OpenCOOD main's train.py may keep only this file
OPENCOOD_LATEST_NAME = "latest.pth"
CODEC_KEY_MARKERS = ("naive_compressor.codec.", "revqom_slots.")


class CheckpointError(UserError, ValueError):
    """A checkpoint is missing, unreadable, or does not fit the model."""


@dataclass
class InitReport:
    """How a baseline checkpoint fitted a (compressed) model.

    Attributes:
        loaded: keys copied from the checkpoint.
        new: model keys the checkpoint lacks (the codec, when it is a baseline).
        unexpected: checkpoint keys the model has no place for.
    """

    loaded: list[str] = field(default_factory=list)
    new: list[str] = field(default_factory=list)
    unexpected: list[str] = field(default_factory=list)

    def summary(self) -> str:
        codec_new = [k for k in self.new if is_codec_key(k)]
        other_new = [k for k in self.new if not is_codec_key(k)]
        lines = [f"loaded {len(self.loaded)} tensors; new: {len(codec_new)} codec tensors"]
        if other_new:
            lines.append(f"missing from the checkpoint (left at initialisation): {', '.join(other_new)}")
        if self.unexpected:
            lines.append(f"in the checkpoint but not in the model (ignored): {', '.join(self.unexpected)}")
        return "\n".join(lines)


def is_codec_key(key: str) -> bool:
    """True for state-dict keys of an attached ReVQom codec."""
    return any(marker in key for marker in CODEC_KEY_MARKERS)


def latest_checkpoint(model_dir: str) -> tuple[str, int] | None:
    """(path, epoch) of the highest ``net_epochN.pth`` in a model dir, or None."""
    found = []
    for path in glob.glob(os.path.join(model_dir, "net_epoch*.pth")):
        match = CHECKPOINT_PATTERN.search(os.path.basename(path))
        if match:
            found.append((int(match.group(1)), path))
    if not found:
        return None
    epoch, path = max(found)
    return path, epoch


def resolve_checkpoint(path: str, epoch: int | str | None = None) -> str:
    """A checkpoint file as given, or the one of a model dir that ``epoch`` names.

    Args:
        path: a ``.pth`` file, or a model dir.
        epoch: in a model dir, ``N`` -> ``net_epochN.pth``; ``"best"`` -> the best-validation
            model ``net_epoch_bestval_atN.pth`` (ours and HEAL's); None -> OpenCOOD's
            ``latest.pth`` when present (as OpenCOOD's ``load_saved_model``), else the
            highest ``net_epochN.pth``.

    Raises:
        CheckpointError: the file does not exist, or the dir has none of the kind asked for.
    """
    if not os.path.isdir(path):
        if not os.path.isfile(path):
            raise CheckpointError(f"checkpoint {path} does not exist")
        return path
    folder = Path(path)
    if epoch == "best":
        found = sorted((int(m.group(1)), p) for p in folder.glob("net_epoch_bestval_at*.pth")
                       if (m := BESTVAL_PATTERN.search(p.name)))
        if not found:
            raise CheckpointError(f"no best-validation checkpoint (net_epoch_bestval_at*.pth) in {path}; "
                                  "it is written when training runs validation")
        return str(found[-1][1])
    if epoch is not None:
        chosen = folder / f"net_epoch{int(epoch)}.pth"
        if not chosen.is_file():
            saved = sorted(int(m.group(1)) for p in folder.glob("net_epoch*.pth") if (m := CHECKPOINT_PATTERN.search(p.name)))
            raise CheckpointError(f"no {chosen.name} in {path}; saved epochs: {saved or 'none'}")
        return str(chosen)
    if (folder / OPENCOOD_LATEST_NAME).is_file():
        return str(folder / OPENCOOD_LATEST_NAME)
    latest = latest_checkpoint(path)
    if latest is None:
        raise CheckpointError(f"no checkpoint in {path} (net_epochN.pth, {OPENCOOD_LATEST_NAME} or "
                              "net_epoch_bestval_atN.pth)")
    return latest[0]


def read_state_dict(path: str) -> dict[str, torch.Tensor]:
    """Load a state dict with ``weights_only=True`` (never unpickle arbitrary objects)."""
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as error:  # torch raises several types for corrupt or unsafe files
        raise CheckpointError(f"cannot read checkpoint {path}: {error}") from error
    if isinstance(state, dict) and "model" in state and isinstance(state["model"], dict):
        state = state["model"]
    if not isinstance(state, dict) or not all(isinstance(v, torch.Tensor) for v in state.values()):
        raise CheckpointError(f"{path} does not hold a state dict of tensors")
    return {k.removeprefix("module."): v for k, v in state.items()}


def _check_shapes(model_state: dict[str, torch.Tensor], state: dict[str, torch.Tensor], path: str) -> None:
    wrong = [
        f"{k}: checkpoint {tuple(v.shape)} vs model {tuple(model_state[k].shape)}"
        for k, v in state.items()
        if k in model_state and model_state[k].shape != v.shape
    ]
    if wrong:
        raise CheckpointError(f"{path} has tensors of the wrong shape: " + "; ".join(wrong))


def init_from_baseline(model: nn.Module, path: str) -> InitReport:
    """Initialise from an uncompressed (or any) checkpoint; codec keys may be absent.

    Raises:
        CheckpointError: unreadable file or wrong shapes.
    """
    path = resolve_checkpoint(path)
    target = getattr(model, "module", model)
    state = read_state_dict(path)
    model_state = target.state_dict()
    _check_shapes(model_state, state, path)
    target.load_state_dict(state, strict=False)
    return InitReport(
        loaded=sorted(k for k in state if k in model_state),
        new=sorted(k for k in model_state if k not in state),
        unexpected=sorted(k for k in state if k not in model_state),
    )


def load_strict(model: nn.Module, path: str) -> str:
    """Load a checkpoint that must fit the model exactly (every key, every shape).

    Unlike OpenCOOD's ``strict=False`` loading, a ReVQom checkpoint loaded into a model
    without the matching codec (or the reverse) is an error naming the keys.

    Returns:
        The checkpoint file used.
    """
    path = resolve_checkpoint(path)
    target = getattr(model, "module", model)
    state = read_state_dict(path)
    model_state = target.state_dict()
    missing = sorted(k for k in model_state if k not in state)
    unexpected = sorted(k for k in state if k not in model_state)
    if missing or unexpected:
        parts = []
        if missing:
            parts.append(f"missing keys ({len(missing)}): {', '.join(missing[:8])}{' ...' if len(missing) > 8 else ''}")
        if unexpected:
            parts.append(
                f"unexpected keys ({len(unexpected)}): {', '.join(unexpected[:8])}{' ...' if len(unexpected) > 8 else ''}"
            )
        hint = ""
        if any(is_codec_key(k) for k in missing + unexpected):
            hint = " (codec keys differ: is `compression: revqom` and its revqom block the same as in training?)"
        raise CheckpointError(f"{path} does not fit the model{hint}: " + "; ".join(parts))
    _check_shapes(model_state, state, path)
    target.load_state_dict(state, strict=True)
    return path


def save_checkpoint(model: nn.Module, optimizer: torch.optim.Optimizer, scheduler: Any, folder: Path,
                    epoch: int, best_validation: float = float("inf")) -> Path:
    """Write ``train_state_epochN.pth`` (optimizer, scheduler, the best validation loss so
    far), then ``net_epochN.pth`` (the model's state dict, as OpenCOOD writes it), each atomically.

    The model file is written last: it is what marks epoch N as saved, so a crash at any
    point leaves epoch N-1 resumable (its two files untouched) or epoch N complete.
    Returns the model file.
    """
    target = getattr(model, "module", model)
    state = {"optimizer": optimizer.state_dict(), "scheduler": scheduler.state_dict(), "epoch": epoch,
             "best_validation": float(best_validation)}
    atomic_write(folder / TRAIN_STATE_NAME.format(epoch=epoch), lambda path: torch.save(state, path))
    return atomic_write(folder / f"net_epoch{epoch}.pth", lambda path: torch.save(target.state_dict(), path))


def save_best_checkpoint(model: nn.Module, folder: Path, epoch: int) -> Path:
    """Write ``net_epoch_bestval_at<epoch>.pth`` (atomically), then remove older best-validation files."""
    target = getattr(model, "module", model)
    path = atomic_write(Path(folder) / BESTVAL_NAME.format(epoch=epoch), lambda p: torch.save(target.state_dict(), p))
    for older in Path(folder).glob("net_epoch_bestval_at*.pth"):
        if older != path:
            older.unlink()
    return path


def read_train_state(folder: Path, epoch: int, reset: bool = False) -> dict[str, Any] | None:
    """The optimizer and scheduler state saved with ``net_epoch<epoch>.pth``.

    Args:
        reset: the user asked for a fresh optimizer and scheduler (``--reset_optimizer``):
            None is returned, whatever is on disk.

    Raises:
        CheckpointError: the file is missing or unreadable (resuming with a silently fresh
            optimizer would change the learning rate and the moments).
    """
    if reset:
        return None
    path = Path(folder) / TRAIN_STATE_NAME.format(epoch=epoch)
    hint = "pass --reset_optimizer to resume the model with a fresh optimizer and scheduler"
    if not path.is_file():
        raise CheckpointError(f"{path} is missing: the optimizer and scheduler of epoch {epoch} cannot be resumed; "
                              f"{hint}")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as error:  # torch raises several types for truncated or foreign files
        raise CheckpointError(f"cannot read {path} ({type(error).__name__}: {error}); {hint}") from error
    if not isinstance(state, dict) or not {"optimizer", "scheduler"} <= set(state):
        raise CheckpointError(f"{path} does not hold an optimizer and a scheduler state; {hint}")
    return state
