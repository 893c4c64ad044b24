"""One :class:`~revqom_plugin.codec.CodecWire` per codec object, so tests keep a codec's tables across calls."""

from __future__ import annotations

import functools

from revqom_plugin.codec import CodecWire, ReVQomCodec


@functools.cache
def wire_of(codec: ReVQomCodec) -> CodecWire:
    """The wire front end of ``codec`` (the same object on every call)."""
    return CodecWire(codec)
