"""OpenCOOD's detection loss plus the codec terms, with OpenCOOD's ``logging`` signature."""

from __future__ import annotations

from typing import Any

import torch
from torch import nn


class ReVQomLoss(nn.Module):
    """``task_loss(output, target) + sum(output['revqom_losses'].values())``.

    Works for any OpenCOOD loss object (``PointPillarLoss`` ...); without codec terms in
    the output (an uncompressed model) it is the task loss unchanged.

    Attributes:
        task_loss: the wrapped OpenCOOD loss.
        loss_dict: the task loss's own ``loss_dict`` plus ``commit``, ``ortho`` and
            ``total_loss`` (task + codec), as floats-in-tensors like OpenCOOD's.
    """

    def __init__(self, task_loss: nn.Module) -> None:
        super().__init__()
        self.task_loss = task_loss
        self.loss_dict: dict[str, torch.Tensor] = {}

    def forward(self, output_dict: dict, target_dict: dict) -> torch.Tensor:
        total = self.task_loss(output_dict, target_dict)
        terms = output_dict.get("revqom_losses", {}) or {}
        task_terms = getattr(self.task_loss, "loss_dict", {}) or {}
        self.loss_dict = {name: value.detach() for name, value in task_terms.items() if torch.is_tensor(value)}
        self.loss_dict["task_loss"] = total.detach()
        for name, value in terms.items():
            total = total + value
            self.loss_dict[name] = value.detach()
        self.loss_dict["total_loss"] = total.detach()
        return total

    def logging(self, epoch: int, batch_id: int, batch_len: int, writer: Any = None, pbar: Any = None) -> None:
        """Write every term to tensorboard (step = epoch * batch_len + batch_id) and the progress bar.

        Same call as OpenCOOD's ``loss.logging(epoch, batch_id, batch_len, writer[, pbar])``,
        and OpenCOOD's tags: ``Regression_loss`` and ``Confidence_loss`` for its terms, plus
        :data:`TENSORBOARD_TAGS` for the codec's and the totals (see :func:`tensorboard_tag`).
        Without a progress bar, one line is printed, as OpenCOOD's losses do.
        """
        values = {name: float(value) for name, value in self.loss_dict.items()}
        step = epoch * batch_len + batch_id
        if writer is not None:
            for name, value in values.items():
                writer.add_scalar(tensorboard_tag(name), value, step)
        if pbar is not None:
            pbar.set_postfix({name: f"{value:.4f}" for name, value in values.items()}, refresh=False)
        else:
            terms = " || ".join(f"{name}: {value:.4f}" for name, value in values.items())
            print(f"[epoch {epoch}][{batch_id + 1}/{batch_len}] || {terms}")


#: loss_dict name -> tensorboard tag (OpenCOOD's own for its terms)
TENSORBOARD_TAGS = {
    "reg_loss": "Regression_loss",
    "conf_loss": "Confidence_loss",
    "dir_loss": "Direction_loss",
    "task_loss": "Task_loss",
    "total_loss": "Total_loss",
    "commit": "Codec_commitment_loss",
    "ortho": "Codec_orthogonality_loss",
    "recon": "Codec_reconstruction_loss",
}


def tensorboard_tag(name: str) -> str:
    """The tag a loss term is logged under: :data:`TENSORBOARD_TAGS`, else ``<name>`` itself."""
    return TENSORBOARD_TAGS.get(name, name)
