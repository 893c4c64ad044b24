"""Read-only sizes (n_q, K, dim, H, W) named after the axes of an array attribute."""

from __future__ import annotations


def axis_length(array_attribute: str, axis: int, doc: str) -> property:
    """A property: ``self.<array_attribute>.shape[axis]`` as an int."""

    def length(self: object) -> int:
        return int(getattr(self, array_attribute).shape[axis])

    return property(length, doc=doc)


class CodebookShape:
    """Sizes of a ``codebooks`` [n_q, K, dim] attribute."""

    num_stages = axis_length("codebooks", 0, "n_q, the number of stages.")
    codebook_size = axis_length("codebooks", 1, "K, codes per stage.")
    dim = axis_length("codebooks", 2, "Channels of a codeword.")


class StagedIndices:
    """Sizes of a message's ``indices`` [stages, rows, cols] of codes in ``[0, codebook_size)``."""

    num_stages = axis_length("indices", 0, "Stages carried by the message.")

    @property
    def bits_per_index(self) -> int:
        """log2(K), the bits of one fixed-rate index."""
        return self.codebook_size.bit_length() - 1  # type: ignore[attr-defined]
