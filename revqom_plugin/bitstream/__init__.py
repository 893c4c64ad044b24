"""Bytes on the wire: index-only messages, codebook fingerprints and codebook files.

Pure numpy (no torch), so a receiver can validate messages without a model. Entropy
coding (format version 2, and the learned context model of :mod:`.context_network`) uses
``constriction``, imported on first use.
"""

from .bundle import (
    BUNDLE_OVERHEAD_BYTES,
    FORMAT_VERSION_BUNDLE,
    RECORD_BYTES,
    bundle_packets,
    decode_bundle,
    is_bundle,
)
from .codebook_file import (
    CodebookFile,
    codebook_file_bytes,
    load_codebooks,
    load_codebooks_bytes,
    save_codebooks,
)
from .codebook_set import FINGERPRINT_PREFIX_BYTES, CodebookSet
from .context_network import ContextNetwork, IntegerLayer, StageNetwork
from .context_network_file import (
    context_network_bytes,
    load_context_network,
    load_context_network_bytes,
    save_context_network,
    with_context_network_file,
    with_fitted_network,
)
from .entropy import decode_indices_network, encode_indices_network
from .errors import (
    BudgetExceededError,
    CodebookFileError,
    CodebookMismatchError,
    CorruptMessageError,
    EntropyTablesRequiredError,
    InconsistentMessageError,
    MessageError,
    MessageTooLargeError,
    TruncatedMessageError,
    UnsupportedVersionError,
)
from .fingerprint import (
    FINGERPRINT_BYTES,
    codebook_fingerprint,
    codebook_set_fingerprint,
)
from .framing import DEFAULT_MAX_SYMBOLS, MAGIC
from .message import (
    FORMAT_VERSION,
    HEADER_BYTES,
    OVERHEAD_BYTES,
    Message,
    decode_message,
    encode_message,
    message_size,
)
from .message_v2 import (
    FLAG_CONTEXT,
    FLAG_ENTROPY,
    FLAG_NETWORK,
    FLAG_TILED,
    FORMAT_VERSION_2,
    HEADER_BYTES_V2,
    OVERHEAD_BYTES_V2,
    TILE_HEADER_BYTES,
    TILE_OVERHEAD_BYTES,
    MessageV2,
    decode_message_v2,
    encode_message_v2,
)
from .packing import (
    bits_for_codebook_size,
    index_dtype,
    pack_indices,
    packed_size,
    unpack_indices,
)
from .registry import CodebookRegistry, RegistryEntry
from .tables import (
    EntropyTables,
    fit_tables,
    order0_entropy_bits,
    quantize_probabilities,
)
from .tiles import (
    Assembly,
    TileAssembler,
    assemble_tiles,
    encode_frame,
    encode_packet,
    encode_tiles,
    tile_grid,
)

__all__ = [
    "BUNDLE_OVERHEAD_BYTES",
    "DEFAULT_MAX_SYMBOLS",
    "FINGERPRINT_BYTES",
    "FINGERPRINT_PREFIX_BYTES",
    "FLAG_CONTEXT",
    "FLAG_ENTROPY",
    "FLAG_NETWORK",
    "FLAG_TILED",
    "FORMAT_VERSION",
    "FORMAT_VERSION_2",
    "FORMAT_VERSION_BUNDLE",
    "HEADER_BYTES",
    "HEADER_BYTES_V2",
    "MAGIC",
    "OVERHEAD_BYTES",
    "OVERHEAD_BYTES_V2",
    "RECORD_BYTES",
    "TILE_HEADER_BYTES",
    "TILE_OVERHEAD_BYTES",
    "Assembly",
    "BudgetExceededError",
    "CodebookFile",
    "CodebookFileError",
    "CodebookMismatchError",
    "CodebookRegistry",
    "CodebookSet",
    "ContextNetwork",
    "CorruptMessageError",
    "EntropyTables",
    "EntropyTablesRequiredError",
    "InconsistentMessageError",
    "IntegerLayer",
    "Message",
    "MessageError",
    "MessageTooLargeError",
    "MessageV2",
    "RegistryEntry",
    "StageNetwork",
    "TileAssembler",
    "TruncatedMessageError",
    "UnsupportedVersionError",
    "assemble_tiles",
    "bits_for_codebook_size",
    "bundle_packets",
    "codebook_file_bytes",
    "codebook_fingerprint",
    "codebook_set_fingerprint",
    "context_network_bytes",
    "decode_bundle",
    "decode_indices_network",
    "decode_message",
    "decode_message_v2",
    "encode_frame",
    "encode_indices_network",
    "encode_message",
    "encode_message_v2",
    "encode_packet",
    "encode_tiles",
    "fit_tables",
    "index_dtype",
    "is_bundle",
    "load_codebooks",
    "load_codebooks_bytes",
    "load_context_network",
    "load_context_network_bytes",
    "message_size",
    "order0_entropy_bits",
    "pack_indices",
    "packed_size",
    "quantize_probabilities",
    "save_codebooks",
    "save_context_network",
    "with_context_network_file",
    "with_fitted_network",
    "tile_grid",
    "unpack_indices",
]
