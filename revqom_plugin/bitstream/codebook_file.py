"""Codebook files for deployment: safetensors (no pickle) with the fingerprint in the metadata."""

from __future__ import annotations

import os
from dataclasses import dataclass, field

import numpy as np
from safetensors import SafetensorError, safe_open
from safetensors.numpy import save_file

from .errors import CodebookFileError, CodebookMismatchError
from .fingerprint import codebook_fingerprint

FILE_FORMAT = "revqom-codebooks"
FILE_VERSION = "1"
_TENSOR_NAME = "codebooks"


@dataclass
class CodebookFile:
    """Contents of a codebook file.

    Attributes:
        codebooks: [n_q, K, dim] float32.
        fingerprint: 16 bytes, checked against the codewords on load.
        metadata: every string entry stored with the file (including format keys).
    """

    codebooks: np.ndarray
    fingerprint: bytes
    metadata: dict[str, str] = field(default_factory=dict)

    @property
    def num_stages(self) -> int:
        return int(self.codebooks.shape[0])

    @property
    def codebook_size(self) -> int:
        return int(self.codebooks.shape[1])

    @property
    def dim(self) -> int:
        return int(self.codebooks.shape[2])


def save_codebooks(path: str | os.PathLike, codebooks: np.ndarray, metadata: dict[str, str] | None = None) -> bytes:
    """Write ``codebooks`` [n_q, K, dim] to a safetensors file; returns the fingerprint.

    ``metadata`` (string keys and values) is stored alongside, e.g. a model name.
    """
    array = np.ascontiguousarray(codebooks, dtype="<f4")
    fingerprint = codebook_fingerprint(array)
    entries = {str(k): str(v) for k, v in (metadata or {}).items()}
    entries.update(
        format=FILE_FORMAT,
        format_version=FILE_VERSION,
        fingerprint=fingerprint.hex(),
        num_stages=str(array.shape[0]),
        codebook_size=str(array.shape[1]),
        dim=str(array.shape[2]),
    )
    save_file({_TENSOR_NAME: array}, os.fspath(path), metadata=entries)
    return fingerprint


def load_codebooks(path: str | os.PathLike) -> CodebookFile:
    """Read and verify a codebook file.

    Raises:
        CodebookFileError: unreadable, not a codebook file, or missing entries.
        CodebookMismatchError: the stored fingerprint does not match the stored codewords.
    """
    try:
        with safe_open(os.fspath(path), framework="numpy") as handle:
            metadata = dict(handle.metadata() or {})
            if _TENSOR_NAME not in handle.keys():
                raise CodebookFileError(f"{path}: no '{_TENSOR_NAME}' tensor")
            array = handle.get_tensor(_TENSOR_NAME)
    except (SafetensorError, OSError) as error:
        raise CodebookFileError(f"{path}: cannot read codebook file ({error})") from error
    if metadata.get("format") != FILE_FORMAT:
        raise CodebookFileError(f"{path}: not a {FILE_FORMAT} file (format={metadata.get('format')!r})")
    if metadata.get("format_version") != FILE_VERSION:
        raise CodebookFileError(f"{path}: unsupported format_version {metadata.get('format_version')!r}")
    if array.ndim != 3 or array.dtype != np.float32:
        raise CodebookFileError(f"{path}: codebooks must be float32 [n_q, K, dim], got {array.dtype} {array.shape}")
    try:
        stored = bytes.fromhex(metadata["fingerprint"])
    except (KeyError, ValueError) as error:
        raise CodebookFileError(f"{path}: missing or malformed fingerprint") from error
    actual = codebook_fingerprint(array)
    if stored != actual:
        raise CodebookMismatchError(expected=actual, received=stored, what=f"codebook file {path}")
    return CodebookFile(codebooks=array, fingerprint=actual, metadata=metadata)
