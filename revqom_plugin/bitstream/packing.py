"""Fixed-width bit packing of code indices (MSB first, big-endian bit order)."""

from __future__ import annotations

import numpy as np

MAX_BITS = 16


def packed_size(count: int, bits: int) -> int:
    """Bytes needed for ``count`` values of ``bits`` bits each."""
    return (count * bits + 7) // 8


def pack_indices(values: np.ndarray, bits: int) -> bytes:
    """Pack non-negative integers below ``2**bits`` at exactly ``bits`` bits each.

    Args:
        values: any-shape integer array, flattened in C order.
        bits: 1..16.

    Returns:
        ``packed_size(values.size, bits)`` bytes; unused bits of the last byte are zero.
    """
    if not 1 <= bits <= MAX_BITS:
        raise ValueError(f"bits must be in 1..{MAX_BITS}, got {bits}")
    flat = np.asarray(values).ravel()
    if flat.size and (flat.min() < 0 or flat.max() >= (1 << bits)):
        raise ValueError(f"values out of range [0, {1 << bits})")
    as_u16 = flat.astype(">u2").view(np.uint8).reshape(-1, 2)
    value_bits = np.unpackbits(as_u16, axis=1)[:, MAX_BITS - bits :]
    return np.packbits(value_bits.ravel()).tobytes()


def unpack_indices(payload: bytes, count: int, bits: int) -> tuple[np.ndarray, bool]:
    """Inverse of :func:`pack_indices`.

    Args:
        payload: exactly ``packed_size(count, bits)`` bytes.
        count: number of values.
        bits: 1..16.

    Returns:
        ([count] int64 values, whether the padding bits after the last value are all zero).
    """
    if len(payload) != packed_size(count, bits):
        raise ValueError(f"payload of {len(payload)} bytes cannot hold exactly {count} x {bits}-bit values")
    all_bits = np.unpackbits(np.frombuffer(payload, dtype=np.uint8))
    padding_clean = not all_bits[count * bits :].any()
    value_bits = np.zeros((count, MAX_BITS), dtype=np.uint8)
    value_bits[:, MAX_BITS - bits :] = all_bits[: count * bits].reshape(count, bits)
    values = np.packbits(value_bits, axis=1).view(">u2").reshape(count).astype(np.int64)
    return values, padding_clean
