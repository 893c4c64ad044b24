"""Files of learned context models: safetensors (no pickle), integer tensors and a digest.

A file holds one :class:`~.context_network.ContextNetwork`: its tensors by name (weights and
embeddings int16, biases and the exponential table int64), and
string metadata: ``format`` (``revqom-context-network``), ``format_version`` (``1``), the
sizes, every layer's shift (JSON), ``digest`` (16 bytes hex over everything), the
``codebook_fingerprint`` of the codebooks whose codes it was fitted on, and a coder
``canary`` (SHA-256 of a fixed map coded with it) that catches a receiver whose
``constriction`` codes differently from the writer's.
"""

from __future__ import annotations

import hashlib
import json
import os

import numpy as np
from safetensors.numpy import save as save_safetensors

from .codebook_set import CodebookSet
from .codebook_file import fingerprint_entry, read_limited, read_safetensors, required_entry, required_int_entry
from .context_network import ContextNetwork, IntegerLayer, StageNetwork
from .entropy import encode_indices_network
from .errors import CodebookFileError, CodebookMismatchError
from .fingerprint import FINGERPRINT_BYTES, codebook_fingerprint

FILE_FORMAT = "revqom-context-network"
FILE_VERSION = "1"
MAX_FILE_BYTES = 64 * 1024 * 1024


def network_canary(network: ContextNetwork) -> str:
    """Hex SHA-256 (16 bytes) of an 8 x 8 map of symbols ``(31 i + 5) mod K``, every stage,
    coded with ``network``."""
    size = network.codebook_size
    grid = ((31 * np.arange(network.num_stages * 64) + 5) % size).reshape(network.num_stages, 8, 8)
    return hashlib.sha256(b"revqom-network-canary-v1" + encode_indices_network(grid, network)).hexdigest()[:32]


def context_network_bytes(network: ContextNetwork, codebook_fingerprint: bytes,
                          metadata: dict[str, str] | None = None) -> bytes:
    """The safetensors bytes of a context-network file (see the module docstring)."""
    if len(codebook_fingerprint) != FINGERPRINT_BYTES:
        raise ValueError(f"codebook_fingerprint must be {FINGERPRINT_BYTES} bytes")
    entries = {str(k): str(v) for k, v in (metadata or {}).items()}
    entries.update(
        format=FILE_FORMAT, format_version=FILE_VERSION,
        num_stages=str(network.num_stages), codebook_size=str(network.codebook_size),
        embed_dim=str(network.embed_dim), hidden_dim=str(network.hidden_dim),
        activation_bits=str(network.activation_bits), precision=str(network.precision),
        shifts=json.dumps(network.shifts(), sort_keys=True), digest=network.digest.hex(),
        codebook_fingerprint=codebook_fingerprint.hex(), canary=network_canary(network),
    )
    tensors = {name: np.ascontiguousarray(array, dtype=_stored_dtype(name)) for name, array in network.tensors().items()}
    return save_safetensors(tensors, metadata=entries)


def save_context_network(path: str | os.PathLike, network: ContextNetwork, codebook_fingerprint: bytes,
                         metadata: dict[str, str] | None = None) -> None:
    """Write ``network`` (fitted on the codes of the codebooks ``codebook_fingerprint``) to ``path``."""
    data = context_network_bytes(network, codebook_fingerprint, metadata)
    with open(os.fspath(path), "wb") as handle:
        handle.write(data)


def load_context_network_bytes(data: bytes, codebook_fingerprint: bytes | None = None,
                               name: str = "context network file") -> tuple[ContextNetwork, dict[str, str]]:
    """Parse and verify a context-network file: ``(network, metadata)``.

    Raises:
        CodebookFileError: unreadable, not such a file, a missing or inconsistent entry or
            tensor, a digest or canary that does not match.
        CodebookMismatchError: ``codebook_fingerprint`` is given and is not the file's.
    """
    tensors, metadata = read_safetensors(data, name, "context network file")
    if metadata.get("format") != FILE_FORMAT or metadata.get("format_version") != FILE_VERSION:
        raise CodebookFileError(f"{name}: not a {FILE_FORMAT} version {FILE_VERSION} file "
                                f"(format={metadata.get('format')!r}, version={metadata.get('format_version')!r})")
    network = _network_from(tensors, metadata, name)
    for key, value in (("num_stages", network.num_stages), ("codebook_size", network.codebook_size),
                       ("embed_dim", network.embed_dim), ("hidden_dim", network.hidden_dim),
                       ("precision", network.precision)):
        if required_entry(metadata, key, name) != str(value):
            raise CodebookFileError(f"{name}: metadata {key} = {metadata[key]!r} does not match the tensors ({value})")
    if required_entry(metadata, "digest", name) != network.digest.hex():
        raise CodebookFileError(f"{name}: the digest does not match the tensors (the file is damaged)")
    stored = fingerprint_entry(metadata, "codebook_fingerprint", name)
    if codebook_fingerprint is not None and stored != codebook_fingerprint:
        raise CodebookMismatchError(expected=codebook_fingerprint, received=stored, what=f"context network {name}")
    if required_entry(metadata, "canary", name) != network_canary(network):
        raise CodebookFileError(f"{name}: canary does not match: this machine's constriction codes differently "
                                "from the writer's (use the same constriction version on both sides)")
    return network, dict(metadata)


def load_context_network(path: str | os.PathLike, codebook_fingerprint: bytes | None = None,
                         max_bytes: int = MAX_FILE_BYTES) -> tuple[ContextNetwork, dict[str, str]]:
    """Read and verify a context-network file (see :func:`load_context_network_bytes`)."""
    data = read_limited(path, max_bytes, "context network file")
    return load_context_network_bytes(data, codebook_fingerprint, name=str(path))


def with_context_network_file(code_set: CodebookSet, path: str | os.PathLike,
                              max_bytes: int = MAX_FILE_BYTES) -> CodebookSet:
    """``code_set`` with the context network of the file ``path``, which must have been
    fitted on the codes of ``code_set``'s codebooks (:func:`with_fitted_network`).

    Raises:
        CodebookFileError: not a valid context-network file, or one whose K or stages do
            not fit the codebooks.
        CodebookMismatchError: fitted on other codebooks.
    """
    network, metadata = load_context_network(path, max_bytes=max_bytes)
    return with_fitted_network(code_set, network, bytes.fromhex(metadata["codebook_fingerprint"]),
                               f"context network {path}")


def with_fitted_network(code_set: CodebookSet, network: ContextNetwork, fitted_on: bytes,
                        name: str = "context network") -> CodebookSet:
    """``code_set`` with ``network``, whose file says it was fitted on the codes of the
    codebooks of version-1 fingerprint ``fitted_on`` (its ``codebook_fingerprint``).

    Raises:
        CodebookMismatchError: ``fitted_on`` is not ``code_set``'s codebooks' fingerprint.
        CodebookFileError: the network's K or stages do not fit the codebooks.
    """
    own = codebook_fingerprint(code_set.codebooks)
    if bytes(fitted_on) != own:
        raise CodebookMismatchError(expected=own, received=bytes(fitted_on), what=name)
    try:
        return code_set.with_network(network)
    except ValueError as error:
        raise CodebookFileError(f"{name}: it does not fit the codebooks ({error})") from error


def _stored_dtype(tensor_name: str) -> str:
    """Weights and embeddings (``|w| <= 4095``) are stored as int16, biases and the exp table as int64."""
    return "<i8" if tensor_name == "exp_table" or tensor_name.endswith(".bias") else "<i2"


def _network_from(tensors: dict[str, np.ndarray], metadata: dict[str, str], name: str) -> ContextNetwork:
    """The network of a file's tensors and shifts; every tensor must be used, int64."""
    num_stages = required_int_entry(metadata, "num_stages", name)
    try:
        shifts = json.loads(required_entry(metadata, "shifts", name))
    except json.JSONDecodeError as error:
        raise CodebookFileError(f"{name}: shifts is not JSON ({error})") from error
    if not isinstance(shifts, dict):
        raise CodebookFileError(f"{name}: shifts must map layer names to integers")
    wrong = sorted(key for key, array in tensors.items() if array.dtype != np.dtype(_stored_dtype(key)))
    if wrong:
        raise CodebookFileError(f"{name}: tensors {wrong} have the wrong type (weights int16, biases and exp_table int64)")
    used: set[str] = set()

    def tensor(key: str) -> np.ndarray:
        if key not in tensors:
            raise CodebookFileError(f"{name}: missing tensor {key!r}")
        used.add(key)
        return tensors[key]

    def layer(stage: int, layer_name: str) -> IntegerLayer:
        key = f"stage{stage}.{layer_name}"
        shift = shifts.get(key)
        if not isinstance(shift, int) or isinstance(shift, bool):
            raise CodebookFileError(f"{name}: no integer shift for {key}")
        return IntegerLayer(tensor(f"{key}.weight"), tensor(f"{key}.bias"), shift)

    try:
        stages = tuple(
            StageNetwork(tensor(f"stage{s}.embedding"), layer(s, "earlier") if s else None,
                         layer(s, "mix") if s else None, layer(s, "above"), layer(s, "hidden"), layer(s, "logits"))
            for s in range(num_stages))
        network = ContextNetwork(stages, tensor("exp_table"), required_int_entry(metadata, "activation_bits", name),
                                 required_int_entry(metadata, "precision", name))
    except CodebookFileError:
        raise
    except ValueError as error:
        raise CodebookFileError(f"{name}: invalid context network ({error})") from error
    unknown = sorted(set(tensors) - used)
    if unknown or len(shifts) != len(network.shifts()):
        raise CodebookFileError(f"{name}: unknown tensors or shifts {unknown or sorted(set(shifts) - set(network.shifts()))}")
    return network
