"""Errors raised for bad messages and bad codebook files.

All derive from :class:`revqom_plugin.errors.UserError` (the package's "bad input, stated in
one line" type, which imports nothing) and from ``ValueError``.
"""

from ..errors import UserError


class MessageError(UserError, ValueError):
    """A message could not be decoded: nothing from it may be used."""


class TruncatedMessageError(MessageError):
    """The message is shorter than its header or its declared payload."""


class CorruptMessageError(MessageError):
    """Bad magic, CRC mismatch, non-zero padding bits or trailing bytes."""


class UnsupportedVersionError(MessageError):
    """The format version or flags are unknown to this decoder."""


class InconsistentMessageError(MessageError):
    """Header fields are out of range or contradict each other or the payload length."""


class MessageTooLargeError(MessageError):
    """The declared size exceeds the decoder's limit."""


class CodebookMismatchError(MessageError):
    """The codebooks that produced the message are not the receiver's codebooks.

    Attributes:
        expected: the receiver's fingerprint (hex).
        received: the fingerprint carried by the message or file (hex).
    """

    def __init__(self, expected: bytes, received: bytes, what: str = "message") -> None:
        self.expected = expected.hex()
        self.received = received.hex()
        super().__init__(
            f"{what} was made with codebooks {self.received}, but the receiver has codebooks {self.expected}"
        )


class CodebookFileError(UserError, ValueError):
    """A codebook file is unreadable, malformed or lacks required entries."""


class EntropyTablesRequiredError(MessageError):
    """An entropy-coded message cannot be decoded without the sender's codebooks and tables."""


class BudgetExceededError(UserError, ValueError):
    """Sender side: not even the smallest message (one stage) fits the byte budget."""
