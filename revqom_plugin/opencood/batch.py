"""OpenCOOD batches on a device."""

from __future__ import annotations

import torch


def to_device(batch: object, device: torch.device) -> object:
    """Move every tensor of a (nested) OpenCOOD batch to ``device``; other values stay as they are."""
    if isinstance(batch, torch.Tensor):
        return batch.to(device)
    if isinstance(batch, dict):
        return {k: to_device(v, device) for k, v in batch.items()}
    if isinstance(batch, list):
        return [to_device(v, device) for v in batch]
    return batch
