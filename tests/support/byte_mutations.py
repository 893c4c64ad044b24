"""Byte-level mutations of valid messages, shared by the fuzz tests of every decoder."""

from __future__ import annotations

import struct
import zlib

from hypothesis import strategies as st

#: mutation kinds every message fuzzer applies (callers may add their own)
COMMON_KINDS = ("flip", "truncate", "insert", "overwrite", "header", "extend")


def refix_crc(data: bytearray | bytes) -> bytes:
    """Recompute the trailing CRC-32 (zlib) over everything before it."""
    body = bytes(data[:-4])
    return body + struct.pack("<I", zlib.crc32(body))


def apply_common_mutation(draw: st.DrawFn, data: bytearray, kind: str, header_bytes: int,
                          max_extend: int) -> bytearray:
    """One mutation of :data:`COMMON_KINDS` (a no-op where it does not apply to ``data``).

    ``header``: an adversarial edit of one header byte after the magic, with the CRC
    recomputed, so only the field checks can catch it.
    """
    if kind == "flip" and data:
        pos = draw(st.integers(0, len(data) - 1))
        data[pos] ^= 1 << draw(st.integers(0, 7))
    elif kind == "truncate":
        data = data[: draw(st.integers(0, len(data)))]
    elif kind == "insert":
        pos = draw(st.integers(0, len(data)))
        data[pos:pos] = draw(st.binary(min_size=1, max_size=8))
    elif kind == "overwrite" and data:
        pos = draw(st.integers(0, len(data) - 1))
        chunk = draw(st.binary(min_size=1, max_size=8))
        data[pos : pos + len(chunk)] = chunk
    elif kind == "header" and len(data) >= header_bytes + 4:
        pos = draw(st.integers(4, header_bytes - 1))
        data[pos] = draw(st.integers(0, 255))
        data = bytearray(refix_crc(data))
    elif kind == "extend":
        data += draw(st.binary(min_size=1, max_size=max_extend))
    return data
