"""Codebook files for deployment: safetensors (no pickle) with the fingerprint in the metadata.

Version 1 holds the codebooks only. Version 2 adds entropy tables (tensors
``entropy_freqs`` and, with a context model, ``context_keys`` and ``context_freqs``), and
its fingerprint covers codebooks and tables. Files without tables are still written as
version 1, byte for byte as before.
"""

from __future__ import annotations

import json
import os
import struct
from dataclasses import dataclass, field

import numpy as np
from safetensors.numpy import load as load_safetensors
from safetensors.numpy import save as save_safetensors

from .codebook_set import CodebookSet
from .entropy import coder_canary
from .errors import CodebookFileError, CodebookMismatchError
from .fingerprint import FINGERPRINT_BYTES
from .shapes import CodebookShape
from .tables import EntropyTables

FILE_FORMAT = "revqom-codebooks"
FILE_VERSION = "1"
FILE_VERSION_TABLES = "2"
DEFAULT_MAX_FILE_BYTES = 256 * 1024 * 1024
_TENSOR_NAME = "codebooks"
_TABLE_TENSORS = ("entropy_freqs", "context_keys", "context_freqs")
_SHAPE_KEYS = ("num_stages", "codebook_size", "dim")  # the axes of the codebooks [n_q, K, dim]
_TABLE_KEYS = ("entropy_precision", "context_rows", "entropy_canary")
_RESERVED_KEYS = ("format", "format_version", "fingerprint", *_SHAPE_KEYS, *_TABLE_KEYS)


@dataclass
class CodebookFile(CodebookShape):
    """Contents of a codebook file.

    Attributes:
        codebooks: [n_q, K, dim] float32.
        fingerprint: 16 bytes, checked against the codewords (and tables) on load.
        metadata: every string entry stored with the file (including format keys).
        tables: the entropy tables (version 2 files), else None.
    """

    codebooks: np.ndarray
    fingerprint: bytes
    metadata: dict[str, str] = field(default_factory=dict)
    tables: EntropyTables | None = None

    @property
    def codebook_set(self) -> CodebookSet:
        return CodebookSet(self.codebooks, self.tables)


def codebook_file_bytes(
    codebooks: np.ndarray | CodebookSet,
    metadata: dict[str, str] | None = None,
    tables: EntropyTables | None = None,
) -> tuple[bytes, bytes]:
    """(safetensors bytes, fingerprint) of a codebook file; see :func:`save_codebooks`.

    Reserved keys in ``metadata`` (format, fingerprint, sizes, table entries) are
    replaced by the values of these codebooks and tables.
    """
    if isinstance(codebooks, CodebookSet):
        if tables is not None and not tables.equals(codebooks.tables):
            raise ValueError("tables given twice (in the CodebookSet and as an argument) and they differ")
        tables = codebooks.tables
        codebooks = codebooks.codebooks
    array = np.ascontiguousarray(codebooks, dtype="<f4")
    code_set = CodebookSet(array, tables)
    entries = {str(k): str(v) for k, v in (metadata or {}).items() if str(k) not in _RESERVED_KEYS}
    entries.update(
        format=FILE_FORMAT,
        format_version=FILE_VERSION if tables is None else FILE_VERSION_TABLES,
        fingerprint=code_set.fingerprint.hex(),
        **{key: str(size) for key, size in zip(_SHAPE_KEYS, array.shape)},
    )
    tensors = {_TENSOR_NAME: array}
    if tables is not None:
        entries.update(entropy_precision=str(tables.precision), context_rows=str(tables.num_context_rows),
                       entropy_canary=coder_canary(tables))
        tensors["entropy_freqs"] = tables.freqs.astype("<u4")
        if tables.has_context:
            tensors["context_keys"] = tables.context_keys.astype("<i4")
            tensors["context_freqs"] = tables.context_freqs.astype("<u4")
    return save_safetensors(tensors, metadata=entries), code_set.fingerprint


def save_codebooks(
    path: str | os.PathLike,
    codebooks: np.ndarray | CodebookSet,
    metadata: dict[str, str] | None = None,
    tables: EntropyTables | None = None,
) -> bytes:
    """Write ``codebooks`` [n_q, K, dim] (or a :class:`CodebookSet`) to a safetensors file.

    ``metadata`` (string keys and values) is stored alongside, e.g. a model name. With
    ``tables`` (or a set that has them) the file is format version 2. Returns the fingerprint.
    """
    data, fingerprint = codebook_file_bytes(codebooks, metadata, tables)
    with open(os.fspath(path), "wb") as handle:
        handle.write(data)
    return fingerprint


def read_safetensors(data: bytes, name: str, what: str = "codebook file") -> tuple[dict[str, np.ndarray], dict[str, str]]:
    """(tensors, ``__metadata__``) of a safetensors buffer; :class:`CodebookFileError` if unreadable."""
    try:
        tensors = load_safetensors(bytes(data))
        (length,) = struct.unpack_from("<Q", data)
        metadata = json.loads(bytes(data[8 : 8 + length]).decode("utf-8")).get("__metadata__") or {}
    except Exception as error:  # safetensors raises its own error type (and others on odd input)
        raise CodebookFileError(f"{name}: cannot read {what} ({error})") from error
    if not isinstance(metadata, dict) or not all(isinstance(v, str) for v in metadata.values()):
        raise CodebookFileError(f"{name}: metadata must be a mapping of strings")
    return tensors, dict(metadata)


def required_entry(metadata: dict[str, str], key: str, name: str) -> str:
    """The metadata entry ``key``; :class:`CodebookFileError` if it is missing."""
    if key not in metadata:
        raise CodebookFileError(f"{name}: missing metadata entry {key!r}")
    return metadata[key]


def required_int_entry(metadata: dict[str, str], key: str, name: str) -> int:
    """The metadata entry ``key`` as a non-negative integer written in canonical decimal."""
    value = required_entry(metadata, key, name)
    if not (value.isascii() and value.isdigit() and str(int(value)) == value):
        raise CodebookFileError(f"{name}: metadata entry {key} = {value!r} is not a non-negative integer")
    return int(value)


def fingerprint_entry(metadata: dict[str, str], key: str, name: str) -> bytes:
    """The metadata entry ``key`` as a 16-byte fingerprint written in hex."""
    text = required_entry(metadata, key, name)
    try:
        value = bytes.fromhex(text)
    except ValueError as error:
        raise CodebookFileError(f"{name}: malformed {key} {text!r}") from error
    if len(value) != FINGERPRINT_BYTES:
        raise CodebookFileError(f"{name}: the {key} must be {FINGERPRINT_BYTES} bytes")
    return value


def load_codebooks_bytes(data: bytes, name: str = "codebook file") -> CodebookFile:
    """Parse and verify the bytes of a codebook file (see :func:`load_codebooks`)."""
    tensors, metadata = read_safetensors(data, name)
    if metadata.get("format") != FILE_FORMAT:
        raise CodebookFileError(f"{name}: not a {FILE_FORMAT} file (format={metadata.get('format')!r})")
    version = required_entry(metadata, "format_version", name)
    if version not in (FILE_VERSION, FILE_VERSION_TABLES):
        raise CodebookFileError(f"{name}: unsupported format_version {version!r}")
    _check_entries(tensors, metadata, version, name)
    array = tensors[_TENSOR_NAME]
    if array.ndim != 3 or array.dtype != np.float32 or 0 in array.shape:
        raise CodebookFileError(f"{name}: codebooks must be float32 [n_q, K, dim], got {array.dtype} {array.shape}")
    if not np.all(np.isfinite(array)):
        raise CodebookFileError(f"{name}: codebooks contain NaN or infinite values")
    stored = fingerprint_entry(metadata, "fingerprint", name)
    tables = _read_tables(tensors, metadata, array.shape, name) if version == FILE_VERSION_TABLES else None
    try:
        actual = CodebookSet(array, tables).fingerprint
    except ValueError as error:
        raise CodebookFileError(f"{name}: {error}") from error
    if stored != actual:
        raise CodebookMismatchError(expected=actual, received=stored, what=f"codebook file {name}")
    for key, size in zip(_SHAPE_KEYS, array.shape):  # redundant with the tensor, so they must agree
        if required_int_entry(metadata, key, name) != size:
            raise CodebookFileError(
                f"{name}: metadata {key} = {metadata[key]} does not match the codebooks [n_q, K, dim] = {array.shape}"
            )
    return CodebookFile(codebooks=array, fingerprint=actual, metadata=metadata, tables=tables)


def _check_entries(tensors: dict[str, np.ndarray], metadata: dict[str, str], version: str, name: str) -> None:
    """The ``codebooks`` tensor is there, and no tensor or table entry the version does not define."""
    if _TENSOR_NAME not in tensors:
        raise CodebookFileError(f"{name}: no '{_TENSOR_NAME}' tensor")
    allowed = {_TENSOR_NAME, *_TABLE_TENSORS} if version == FILE_VERSION_TABLES else {_TENSOR_NAME}
    unknown = sorted(set(tensors) - allowed)
    if unknown:
        raise CodebookFileError(f"{name}: unknown tensors {unknown} in a format_version {version} file")
    table_keys = sorted(set(_TABLE_KEYS) & set(metadata))
    if version == FILE_VERSION and table_keys:
        raise CodebookFileError(f"{name}: entropy-table entries {table_keys} in a format_version 1 file")


def _read_tables(tensors: dict[str, np.ndarray], metadata: dict[str, str], shape: tuple, name: str) -> EntropyTables:
    """The entropy tables of a version-2 file, checked against its metadata and ``shape`` [n_q, K, dim]."""
    if "entropy_freqs" not in tensors:
        raise CodebookFileError(f"{name}: format_version 2 without 'entropy_freqs'")
    freqs = tensors["entropy_freqs"]
    keys, rows = tensors.get("context_keys"), tensors.get("context_freqs")
    if freqs.dtype != np.uint32 or (keys is not None and keys.dtype != np.int32) or (
        rows is not None and rows.dtype != np.uint32
    ):
        raise CodebookFileError(f"{name}: entropy_freqs and context_freqs must be uint32, context_keys int32")
    if freqs.shape != tuple(shape[:2]):
        raise CodebookFileError(f"{name}: entropy_freqs {freqs.shape} do not fit codebooks {tuple(shape)}")
    precision = required_int_entry(metadata, "entropy_precision", name)
    context_rows = required_int_entry(metadata, "context_rows", name)
    if context_rows != (0 if keys is None else len(keys)):
        raise CodebookFileError(f"{name}: context_rows = {context_rows} does not match the context tensors")
    try:
        tables = EntropyTables(freqs, precision, keys, rows)
    except ValueError as error:
        raise CodebookFileError(f"{name}: invalid entropy tables ({error})") from error
    if required_entry(metadata, "entropy_canary", name) != coder_canary(tables):
        raise CodebookFileError(
            f"{name}: entropy_canary does not match: the file is damaged, or this machine's constriction "
            "codes differently from the writer's (use the same constriction version on both sides)"
        )
    return tables


def load_codebooks(path: str | os.PathLike, max_bytes: int = DEFAULT_MAX_FILE_BYTES) -> CodebookFile:
    """Read and verify a codebook file (format version 1 or 2).

    Raises:
        CodebookFileError: unreadable, larger than ``max_bytes``, not a codebook file, a
            missing reserved entry, sizes that disagree with the codebooks, a tensor or
            entry the format version does not define, invalid tables.
        CodebookMismatchError: the stored fingerprint does not match the stored codewords
            and tables.
    """
    return load_codebooks_bytes(read_limited(path, max_bytes), name=str(path))


def read_limited(path: str | os.PathLike, max_bytes: int, what: str = "codebook file") -> bytes:
    """The bytes of ``path``; :class:`CodebookFileError` if unreadable or over ``max_bytes``."""
    try:
        size = os.stat(os.fspath(path)).st_size
        if size > max_bytes:
            raise CodebookFileError(f"{path}: {size} bytes exceed the limit of {max_bytes}")
        with open(os.fspath(path), "rb") as handle:
            data = handle.read(max_bytes + 1)
    except OSError as error:
        raise CodebookFileError(f"{path}: cannot read {what} ({error})") from error
    if len(data) > max_bytes:
        raise CodebookFileError(f"{path}: larger than the limit of {max_bytes} bytes")
    return data


def reserved_metadata_keys() -> tuple[str, ...]:
    return _RESERVED_KEYS
