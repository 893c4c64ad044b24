"""revqom-plugin: residual-VQ feature compression for collaborative perception (OpenCOOD plug-in).

Layers:
    revqom_plugin.codec      the codec in pure torch
    revqom_plugin.bitstream  bytes on the wire (numpy only)
    revqom_plugin.opencood   everything that touches OpenCOOD
    revqom_plugin.sim        synthetic OPV2V-format data
"""

from .codec import CodecOutput, ReVQomCodec, ResidualVQ

__version__ = "0.1.0"

__all__ = ["CodecOutput", "ReVQomCodec", "ResidualVQ", "__version__"]
