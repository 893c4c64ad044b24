"""Codebook fingerprints: the identity of a set of codebooks, carried in every message."""

from __future__ import annotations

import hashlib
import struct

import numpy as np

FINGERPRINT_BYTES = 16
_DOMAIN = b"revqom-codebooks-v1"


def codebook_fingerprint(codebooks: np.ndarray) -> bytes:
    """First 16 bytes of SHA-256 over (K, n_q, dim) and the float32 codewords.

    Args:
        codebooks: [n_q, K, dim] array (converted to little-endian float32).

    Returns:
        16 bytes. Any change of a single codeword bit, of K, n_q or dim changes it.
    """
    array = np.ascontiguousarray(codebooks, dtype="<f4")
    if array.ndim != 3:
        raise ValueError(f"codebooks must have shape [n_q, K, dim], got {array.shape}")
    num_stages, codebook_size, dim = array.shape
    digest = hashlib.sha256()
    digest.update(_DOMAIN)
    digest.update(struct.pack("<III", codebook_size, num_stages, dim))
    digest.update(array.tobytes())
    return digest.digest()[:FINGERPRINT_BYTES]
