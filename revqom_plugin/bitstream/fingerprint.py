"""Codebook fingerprints: the identity of a set of codebooks, carried in every message."""

from __future__ import annotations

import hashlib
import struct
from typing import Any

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
    return _digest(_DOMAIN, codebooks).digest()[:FINGERPRINT_BYTES]


def _digest(domain: bytes, codebooks: np.ndarray) -> Any:
    """SHA-256 state after ``domain``, ``K, n_q, dim`` (uint32 LE) and the float32 LE codewords."""
    array = np.ascontiguousarray(codebooks, dtype="<f4")
    if array.ndim != 3:
        raise ValueError(f"codebooks must have shape [n_q, K, dim], got {array.shape}")
    num_stages, codebook_size, dim = array.shape
    digest = hashlib.sha256()
    digest.update(domain)
    digest.update(struct.pack("<III", codebook_size, num_stages, dim))
    digest.update(array.tobytes())
    return digest


_DOMAIN_V2 = b"revqom-codebooks-v2"


def codebook_set_fingerprint(codebooks: np.ndarray, tables: object | None = None,
                             network: object | None = None) -> bytes:
    """Identity of codebooks plus entropy tables and a learned context model.

    Without tables and network this is exactly :func:`codebook_fingerprint` (version 1).
    Otherwise: the first 16 bytes of SHA-256 over ``revqom-codebooks-v2``, ``K, n_q, dim``
    (three little-endian uint32), the float32 codewords, then with tables
    ``tables.canonical_bytes()`` (precision, has-context flag and context row count R as
    uint32, the order-0 frequencies [n_q, K] uint32, then, with a context model, the
    context keys [R, 3] int32 and frequencies [R, K] uint32, all little-endian), without
    them the 9 bytes ``no-tables``; then with a network ``revqom-context-network`` and its
    16-byte :attr:`~.context_network.ContextNetwork.digest`. A set with tables and no
    network keeps the fingerprint it had before networks existed. Any change of a codeword
    bit, of one frequency or of one network weight changes it.
    """
    if tables is None and network is None:
        return codebook_fingerprint(codebooks)
    digest = _digest(_DOMAIN_V2, codebooks)
    digest.update(b"no-tables" if tables is None else tables.canonical_bytes())  # type: ignore[attr-defined]
    if network is not None:
        digest.update(b"revqom-context-network")
        digest.update(network.digest)  # type: ignore[attr-defined]
    return digest.digest()[:FINGERPRINT_BYTES]
