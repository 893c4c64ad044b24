"""One :class:`~revqom_plugin.codec.CodecWire` per codec object, so tests keep a codec's tables across calls."""

from __future__ import annotations

import functools

import torch

from revqom_plugin.codec import CodecWire, ReVQomCodec


@functools.cache
def wire_of(codec: ReVQomCodec) -> CodecWire:
    """The wire front end of ``codec`` (the same object on every call)."""
    return CodecWire(codec)


def trained_codec(shape: tuple[int, int, int] = (2, 8, 8), **kwargs) -> tuple[ReVQomCodec, torch.Tensor]:
    """A codec (``channels`` 32, ``reduction`` 4 unless given) after one training-mode pass
    over a random ``[B, C, H, W]`` batch (``shape`` = B, H, W), in eval mode; and the batch."""
    codec = ReVQomCodec(**({"channels": 32, "reduction": 4} | kwargs))
    x = torch.randn(shape[0], codec.channels, shape[1], shape[2])
    codec.train()
    codec(x)
    return codec.eval(), x
