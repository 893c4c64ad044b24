"""Codec health during training, as tensorboard scalars.

Per codec slot (``Codec/slot<i>/...``, one per place a codec sits: one for CoBEVT,
one per fused scale for Where2comm) and per RVQ stage, measured on the codes of the
last training batch: perplexity (exp of the code entropy, 1..K), codes used, share of
the most used code, dead codes (EMA count below the revival threshold); per slot the
fixed-rate bits per pixel (``n_q log2 K``), the empirical order-0 index entropy in bits
per pixel (what an ideal order-0 coder fitted to these codes would spend) and the
relative reconstruction error ``||F_hat - F||^2 / ||F||^2`` of the batch.
"""

from __future__ import annotations

import math

from torch import nn

from ..codec.diagnostics import usage_report
from .slots import codec_slots


def codec_health_scalars(model: nn.Module) -> dict[str, float]:
    """Tag -> value for every codec slot of ``model`` that has seen a training batch
    (empty for a model without codec)."""
    scalars: dict[str, float] = {}
    for i, slot in enumerate(codec_slots(model)):
        record = slot.last
        if record is None or record.indices is None:
            continue
        prefix = f"Codec/slot{i}"
        entropy_bits = 0.0
        for row in usage_report(slot.codec.quantizer, record.indices.detach()):
            stage = f"{prefix}/stage{row['stage']}"
            scalars[f"{stage}/perplexity"] = row["perplexity"]
            scalars[f"{stage}/codes_used"] = float(row["codes_used"])
            scalars[f"{stage}/top_code_share"] = row["top_code_share"]
            scalars[f"{stage}/dead_codes"] = float(row["dead_codes"])
            entropy_bits += math.log2(max(row["perplexity"], 1.0))
        scalars[f"{prefix}/bits_per_pixel"] = float(slot.codec.bits_per_pixel)
        scalars[f"{prefix}/index_entropy_bits_per_pixel"] = entropy_bits
        if record.relative_error is not None:
            scalars[f"{prefix}/relative_reconstruction_error"] = float(record.relative_error)
    return scalars
