"""revqom-plugin: residual-VQ feature compression for collaborative perception (OpenCOOD plug-in).

Layers:
    revqom_plugin.codec      the codec in pure torch
    revqom_plugin.bitstream  bytes on the wire (numpy only)
    revqom_plugin.opencood   everything that touches OpenCOOD
    revqom_plugin.sim        synthetic OPV2V-format data

The codec classes below are imported on first use, so a receiver that only needs
``revqom_plugin.bitstream`` does not import torch.
"""

from typing import Any

__version__ = "0.1.0"

__all__ = ["CodecOutput", "CodecWire", "ReVQomCodec", "ResidualVQ", "__version__"]


def __getattr__(name: str) -> Any:
    if name in ("CodecOutput", "CodecWire", "ReVQomCodec", "ResidualVQ"):
        from . import codec

        return getattr(codec, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
