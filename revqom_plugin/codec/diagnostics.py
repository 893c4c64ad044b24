"""Codebook health: per-stage usage histograms, perplexity and dead codes."""

from __future__ import annotations

import torch

from .rvq import ResidualVQ


def code_usage(indices: torch.Tensor, codebook_size: int) -> torch.Tensor:
    """Histogram of codes per stage.

    Args:
        indices: [N, n_q, H, W] integer codes.
        codebook_size: K.

    Returns:
        [n_q, K] int64 counts (pixels per code).
    """
    if indices.dim() != 4:
        raise ValueError(f"expected indices [N, n_q, H, W], got shape {tuple(indices.shape)}")
    per_stage = indices.long().transpose(0, 1).reshape(indices.shape[1], -1)
    return torch.stack([torch.bincount(stage, minlength=codebook_size) for stage in per_stage])


def perplexity(usage: torch.Tensor) -> torch.Tensor:
    """exp(entropy) of each stage's code distribution: [n_q, K] counts -> [n_q] in [1, K]."""
    probs = usage.double() / usage.sum(dim=1, keepdim=True).clamp(min=1)
    entropy = -(probs * probs.clamp(min=1e-30).log()).sum(dim=1)
    return entropy.exp()


def dead_codes(quantizer: ResidualVQ) -> torch.Tensor:
    """[n_q] number of codes whose EMA count is below the quantizer's dead-code threshold."""
    return (quantizer.ema_counts < quantizer.dead_code_threshold).sum(dim=1)


def usage_report(quantizer: ResidualVQ, indices: torch.Tensor) -> list[dict[str, float]]:
    """One row per stage: codes used, perplexity, share of the most used code, dead codes."""
    usage = code_usage(indices, quantizer.codebook_size)
    ppl = perplexity(usage)
    dead = dead_codes(quantizer)
    total = usage.sum(dim=1).clamp(min=1)
    return [
        {
            "stage": stage,
            "codes_used": int((usage[stage] > 0).sum()),
            "perplexity": float(ppl[stage]),
            "top_code_share": float(usage[stage].max() / total[stage]),
            "dead_codes": int(dead[stage]),
        }
        for stage in range(quantizer.num_stages)
    ]
