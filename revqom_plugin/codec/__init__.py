"""The ReVQom codec in pure torch (no OpenCOOD import)."""

from .diagnostics import code_usage, dead_codes, perplexity, usage_report
from .kmeans import kmeans
from .nearest import nearest_codeword
from .resilience import fallback_invalid, fuse_with_fallback
from .revqom import CodecOutput, ReVQomCodec, default_groups
from .rvq import QuantizerOutput, ResidualVQ

__all__ = [
    "CodecOutput", "QuantizerOutput", "ReVQomCodec", "ResidualVQ", "code_usage", "dead_codes",
    "default_groups", "fallback_invalid", "fuse_with_fallback", "kmeans", "nearest_codeword", "perplexity",
    "usage_report",
]
