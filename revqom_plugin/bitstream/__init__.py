"""Bytes on the wire: index-only messages, codebook fingerprints and codebook files.

Pure numpy (no torch), so a receiver can validate messages without a model.
"""

from .codebook_file import CodebookFile, load_codebooks, save_codebooks
from .errors import (
    CodebookFileError,
    CodebookMismatchError,
    CorruptMessageError,
    InconsistentMessageError,
    MessageError,
    MessageTooLargeError,
    TruncatedMessageError,
    UnsupportedVersionError,
)
from .fingerprint import FINGERPRINT_BYTES, codebook_fingerprint
from .message import (
    FORMAT_VERSION,
    HEADER_BYTES,
    MAGIC,
    OVERHEAD_BYTES,
    Message,
    bits_for_codebook_size,
    decode_message,
    encode_message,
    message_size,
)
from .packing import pack_indices, packed_size, unpack_indices

__all__ = [
    "CodebookFile", "CodebookFileError", "CodebookMismatchError", "CorruptMessageError",
    "FINGERPRINT_BYTES", "FORMAT_VERSION", "HEADER_BYTES", "InconsistentMessageError", "MAGIC",
    "Message", "MessageError", "MessageTooLargeError", "OVERHEAD_BYTES", "TruncatedMessageError",
    "UnsupportedVersionError", "bits_for_codebook_size", "codebook_fingerprint", "decode_message",
    "encode_message", "load_codebooks", "message_size", "pack_indices", "packed_size",
    "save_codebooks", "unpack_indices",
]
