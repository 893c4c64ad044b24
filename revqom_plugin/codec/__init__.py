"""The ReVQom codec in pure torch (no OpenCOOD import).

* :mod:`.rvq`, :mod:`.kmeans`, :mod:`.nearest` - the residual vector quantizer;
* :mod:`.revqom` - :class:`ReVQomCodec`, the network (bottleneck, RVQ, expansion);
* :mod:`.wire` - :class:`CodecWire`, a codec's messages, tiles, entropy tables, codebook files;
* :mod:`.link` - :func:`transmit`, a frame's maps over a simulated :class:`Link`;
* :mod:`.resilience` - loss fallback; :mod:`.diagnostics` - codebook health.
"""

from .diagnostics import code_usage, dead_codes, perplexity, usage_report
from .kmeans import kmeans
from .link import PLAIN_LINK, Link, Transmission, feature_content, transmit
from .nearest import nearest_codeword
from .resilience import fallback_invalid
from .revqom import NORMALIZATIONS, CodecOutput, ReVQomCodec, default_groups
from .rvq import QuantizerOutput, ResidualVQ
from .wire import CodecWire

__all__ = [
    "NORMALIZATIONS", "PLAIN_LINK", "CodecOutput", "CodecWire", "Link", "QuantizerOutput", "ReVQomCodec", "ResidualVQ", "Transmission",
    "code_usage", "dead_codes", "default_groups", "fallback_invalid", "feature_content", "kmeans", "nearest_codeword",
    "perplexity", "transmit", "usage_report",
]
