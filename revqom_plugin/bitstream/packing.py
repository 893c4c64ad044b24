"""Fixed-width bit packing of code indices (MSB first, big-endian bit order)."""

from __future__ import annotations

import numpy as np

MAX_BITS = 16
#: Groups of 8 values unpacked per step: bounds the temporaries of :func:`unpack_indices`
#: to about a MiB whatever the payload size.
_GROUPS_PER_BLOCK = 1 << 16


def bits_for_codebook_size(codebook_size: int) -> int:
    """log2(K) for a power-of-two K in 2..65536, else ``ValueError``."""
    if codebook_size < 2 or codebook_size & (codebook_size - 1) or codebook_size > (1 << MAX_BITS):
        raise ValueError(f"codebook_size must be a power of two in 2..{1 << MAX_BITS}, got {codebook_size}")
    return codebook_size.bit_length() - 1


def index_dtype(codebook_size: int) -> np.dtype:
    """The smallest dtype holding codes in ``[0, K)`` that numpy and torch both reduce.

    uint8 for K <= 256, int16 for K <= 32768, else int32 (torch has no ``min`` / ``max``
    for uint16, and decoded indices go to torch as they are).
    """
    if codebook_size <= 1 << 8:
        return np.dtype(np.uint8)
    if codebook_size <= 1 << 15:
        return np.dtype(np.int16)
    return np.dtype(np.int32)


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


def unpack_indices(payload: bytes | bytearray | memoryview, count: int, bits: int) -> tuple[np.ndarray, bool]:
    """Inverse of :func:`pack_indices`, without expanding the payload bit by bit.

    Every 8 consecutive values fill exactly ``bits`` bytes, so the payload is read as
    groups [G, bits] of bytes and each of the 8 values of a group is cut out of at most 3
    of its bytes with shifts. Memory: the output plus a few MiB of temporaries.

    Args:
        payload: exactly ``packed_size(count, bits)`` bytes (any bytes-like object).
        count: number of values.
        bits: 1..16.

    Returns:
        ([count] values of :func:`index_dtype` ``(2**bits)``, whether the padding bits
        after the last value are all zero).
    """
    if not 1 <= bits <= MAX_BITS:
        raise ValueError(f"bits must be in 1..{MAX_BITS}, got {bits}")
    buffer = np.frombuffer(payload, dtype=np.uint8)
    if buffer.size != packed_size(count, bits):
        raise ValueError(f"payload of {buffer.size} bytes cannot hold exactly {count} x {bits}-bit values")
    groups = -(-count // 8)
    values = np.empty((groups, 8), dtype=index_dtype(1 << bits))
    for start in range(0, groups, _GROUPS_PER_BLOCK):
        stop = min(groups, start + _GROUPS_PER_BLOCK)
        _unpack_groups(_group_bytes(buffer, start, stop, bits), bits, values[start:stop])
    return values.reshape(-1)[:count], _padding_clean(buffer, count, bits)


def _group_bytes(buffer: np.ndarray, start: int, stop: int, bits: int) -> np.ndarray:
    """Bytes [stop - start, bits] of groups ``start..stop-1``; the last group is zero-filled
    where the payload ends before it."""
    chunk = buffer[start * bits : stop * bits]
    missing = (stop - start) * bits - chunk.size
    if missing:
        chunk = np.concatenate([chunk, np.zeros(missing, dtype=np.uint8)])
    return chunk.reshape(stop - start, bits)


def _unpack_groups(group_bytes: np.ndarray, bits: int, out: np.ndarray) -> None:
    """``out`` [G, 8] = the 8 values of ``bits`` bits packed MSB first in each row of
    ``group_bytes`` [G, bits] uint8."""
    mask = (1 << bits) - 1
    for slot in range(8):
        first_bit = slot * bits
        first_byte, last_byte = first_bit // 8, (first_bit + bits - 1) // 8
        window = group_bytes[:, first_byte]
        if last_byte > first_byte:  # the value spans 2 or 3 bytes: join them big-endian
            window = window.astype(np.uint32)
            for column in range(first_byte + 1, last_byte + 1):
                window <<= 8
                window |= group_bytes[:, column]
        unused_low_bits = 8 * (last_byte - first_byte + 1) - first_bit % 8 - bits
        out[:, slot] = (window >> unused_low_bits) & mask


def _padding_clean(buffer: np.ndarray, count: int, bits: int) -> bool:
    """Whether the bits of the last byte after ``count`` values of ``bits`` bits are zero."""
    used = count * bits % 8
    return used == 0 or not int(buffer[-1]) & ((1 << (8 - used)) - 1)
