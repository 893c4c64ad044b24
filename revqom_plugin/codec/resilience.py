"""Loss handling on the receiver: use collaborator features only where they arrived."""

from __future__ import annotations

import torch


def fallback_invalid(
    collaborators: torch.Tensor,
    valid: torch.Tensor,
    ego: torch.Tensor | None = None,
    fallback: str = "ego",
) -> torch.Tensor:
    """Replace collaborator pixels whose packets were lost.

    Args:
        collaborators: [N, C, H, W] reconstructed features of N collaborators (already in
            the ego frame, or not: the mask must be in the same frame as the features).
        valid: [N, H, W] bool (or [H, W] for all), True where the pixel arrived.
        ego: the ego features (required for ``fallback="ego"``): [C, H, W] or
            [1, C, H, W] for one ego, or [N, C, H, W], one per row (each collaborator's
            own sample's ego, when a batch holds several samples).
        fallback: ``"ego"``: invalid pixels take the ego's features, so a fusion that
            averages or attends over agents sees no information there beyond the ego's;
            ``"zeros"``: invalid pixels are zero (no evidence).

    Returns:
        [N, C, H, W]: ``collaborators`` where valid, else the fallback.
    """
    if collaborators.dim() != 4:
        raise ValueError(f"collaborators must be [N, C, H, W], got {tuple(collaborators.shape)}")
    n, c, h, w = collaborators.shape
    valid = valid.to(device=collaborators.device, dtype=torch.bool)
    if valid.dim() == 2:
        valid = valid.expand(n, h, w)
    if tuple(valid.shape) != (n, h, w):
        raise ValueError(f"valid must be [{n}, {h}, {w}] or [{h}, {w}], got {tuple(valid.shape)}")
    if fallback == "zeros":
        replacement = torch.zeros((), dtype=collaborators.dtype, device=collaborators.device)
    elif fallback == "ego":
        if ego is None:
            raise ValueError("fallback='ego' needs the ego features")
        if tuple(ego.shape) in ((c, h, w), (1, c, h, w)):
            replacement = ego.reshape(1, c, h, w)
        elif tuple(ego.shape) == (n, c, h, w):
            replacement = ego
        else:
            raise ValueError(f"ego must be [C, H, W], [1, C, H, W] or [N, C, H, W] = [{n}, {c}, {h}, {w}], "
                             f"got {tuple(ego.shape)}")
        replacement = replacement.to(device=collaborators.device, dtype=collaborators.dtype)
    else:
        raise ValueError(f"fallback must be 'ego' or 'zeros', got {fallback!r}")
    return torch.where(valid[:, None], collaborators, replacement)
