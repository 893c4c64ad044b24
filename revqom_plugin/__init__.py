"""revqom-plugin: residual-VQ feature compression for collaborative perception (OpenCOOD plug-in).

Rooms, from the top down (a room imports only from rooms below it; docs/architecture.md):
    revqom_plugin.experiments  demo, sweep, compare, figures
    revqom_plugin.opencood     everything that touches OpenCOOD: bridge, shims, models, datasets
    revqom_plugin.deploy       codebook files tool, loopback sender/receiver
    revqom_plugin.sim          synthetic OPV2V/DAIR-format data (ray-cast LiDAR)
    revqom_plugin.codec        the codec in pure torch, its wire and link models
    revqom_plugin.fusion       pure-torch fusion networks
    revqom_plugin.plots        matplotlib figures
    revqom_plugin.formats      YAML and DAIR file layouts
    revqom_plugin.bitstream    bytes on the wire (numpy only)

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
