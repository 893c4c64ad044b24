"""ReVQom: 1x1 bottleneck + residual VQ + channel expansion, with index-only messages."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import torch
from torch import nn

from ..bitstream import (
    CodebookMismatchError,
    InconsistentMessageError,
    Message,
    MessageError,
    bits_for_codebook_size,
    codebook_fingerprint,
    decode_message,
    encode_message,
    load_codebooks,
    save_codebooks,
)
from .rvq import ResidualVQ


@dataclass
class CodecOutput:
    """What :meth:`ReVQomCodec.forward` returns.

    Attributes:
        features: [N, C, H, W] reconstruction of the input features.
        indices: [N, n_q, H, W] int64 codes that would be transmitted.
        losses: weighted scalar losses, ``commit`` and ``ortho``, to add to the task loss.
        bits_per_pixel: fixed-rate cost, ``n_q * log2(K)`` bits per BEV pixel per agent.
    """

    features: torch.Tensor
    indices: torch.Tensor
    losses: dict[str, torch.Tensor] = field(default_factory=dict)
    bits_per_pixel: float = 0.0


def default_groups(reduced_channels: int) -> int:
    """GroupNorm groups used when none are given: gcd(C_r, 4) (4 groups at C_r = 16)."""
    return math.gcd(reduced_channels, 4)


class ReVQomCodec(nn.Module):
    """The paper's codec (protocol table), one instance shared by all agents.

    Sender: ``F_r = GroupNorm(Conv1x1(F))`` (C -> C_r), then n_q-stage RVQ.
    Receiver: ``z_q = sum of codewords``; ``z'_q = ReLU(Conv1x1(z_q))`` (post-affine,
    C_r -> C_r); ``F_hat = ReLU(Conv1x1(GroupNorm(z'_q)))`` (C_r -> C).

    Args:
        channels: C, channels of the BEV features (256 in OpenCOOD's PointPillars).
        reduction: channel reduction ratio C_rr; C_r = C / C_rr must be an integer.
        codebook_size: K per stage (a power of two, for the bitstream).
        num_stages: n_q.
        ema_alpha: weight of the new value in the codebook EMA (paper: 0.8; ``decay = 1 - alpha``).
        commit_weight: beta of the commitment loss ``beta * mean((sg[z_q] - z)^2)``.
        ortho_weight: lambda of ``lambda * ||W_e W_e^T - I_{C_r}||_F^2`` on the encoder conv.
        groups: GroupNorm groups for the two C_r-channel norms (default :func:`default_groups`).
        **quantizer_options: passed to :class:`ResidualVQ` (``kmeans_init``,
            ``kmeans_iters``, ``dead_code_threshold``, ``eps``, ``sync_distributed``).
    """

    def __init__(
        self,
        channels: int = 256,
        reduction: int = 16,
        codebook_size: int = 64,
        num_stages: int = 3,
        ema_alpha: float = 0.8,
        commit_weight: float = 0.05,
        ortho_weight: float = 1e-4,
        groups: int | None = None,
        **quantizer_options: object,
    ) -> None:
        super().__init__()
        if channels < 1 or reduction < 1 or channels % reduction:
            raise ValueError(f"reduction ({reduction}) must divide channels ({channels})")
        bits_for_codebook_size(codebook_size)
        reduced = channels // reduction
        groups = default_groups(reduced) if groups is None else groups
        if groups < 1 or reduced % groups:
            raise ValueError(f"groups ({groups}) must divide the reduced channels C_r = {reduced}")
        if commit_weight < 0 or ortho_weight < 0:
            raise ValueError("commit_weight and ortho_weight must be >= 0")
        self.channels = channels
        self.reduced_channels = reduced
        self.commit_weight = commit_weight
        self.ortho_weight = ortho_weight
        self.encoder = nn.Sequential(nn.Conv2d(channels, reduced, 1), nn.GroupNorm(groups, reduced))
        self.quantizer = ResidualVQ(
            reduced, codebook_size=codebook_size, num_stages=num_stages, ema_alpha=ema_alpha,
            **quantizer_options,  # type: ignore[arg-type]
        )
        self.decoder = nn.Sequential(
            nn.Conv2d(reduced, reduced, 1),
            nn.ReLU(inplace=True),
            nn.GroupNorm(groups, reduced),
            nn.Conv2d(reduced, channels, 1),
            nn.ReLU(inplace=True),
        )

    @property
    def bits_per_pixel(self) -> float:
        """``n_q * log2(K)`` bits per pixel per agent (fixed-rate)."""
        return self.quantizer.bits_per_pixel

    @property
    def compression_ratio(self) -> float:
        """Raw fp32 features (32 * C bits per pixel) over the fixed-rate index cost."""
        return 32.0 * self.channels / self.bits_per_pixel

    def _check_features(self, features: torch.Tensor) -> None:
        if features.dim() != 4 or features.shape[1] != self.channels:
            raise ValueError(
                f"expected features of shape [N, {self.channels}, H, W], got {tuple(features.shape)}"
            )

    def ortho_loss(self) -> torch.Tensor:
        """Unweighted ``||W_e W_e^T - I||_F^2`` of the encoder's [C_r, C] weight."""
        weight = self.encoder[0].weight.flatten(1)
        gram = weight @ weight.t()
        eye = torch.eye(self.reduced_channels, device=weight.device, dtype=weight.dtype)
        return (gram - eye).square().sum()

    def forward(self, features: torch.Tensor) -> CodecOutput:
        """Encode, quantize (EMA update in training) and decode; [N, C, H, W] -> same shape."""
        self._check_features(features)
        quantized = self.quantizer(self.encoder(features))
        losses = {
            "commit": self.commit_weight * quantized.commit_loss,
            "ortho": self.ortho_weight * self.ortho_loss(),
        }
        return CodecOutput(
            features=self.decoder(quantized.quantized),
            indices=quantized.indices,
            losses=losses,
            bits_per_pixel=self.bits_per_pixel,
        )

    # ------------------------------------------------------------------ inference API
    @torch.no_grad()
    def encode(self, features: torch.Tensor) -> torch.Tensor:
        """[N, C, H, W] features -> [N, n_q, H, W] int64 codes (no EMA update)."""
        self._check_features(features)
        return self.quantizer.encode(self.encoder(features))

    @torch.no_grad()
    def decode(self, indices: torch.Tensor) -> torch.Tensor:
        """[N, n_q, H, W] codes -> [N, C, H, W] reconstructed features."""
        z_q = self.quantizer.decode(indices.to(self.quantizer.codebooks.device))
        return self.decoder(z_q.to(self.decoder[0].weight.dtype))

    def fingerprint(self) -> bytes:
        """16-byte identity of the current codebooks (see :func:`codebook_fingerprint`)."""
        return codebook_fingerprint(self.quantizer.codebooks.detach().cpu().numpy())

    @torch.no_grad()
    def compress(self, features: torch.Tensor) -> list[bytes]:
        """One wire message per agent: [N, C, H, W] -> N byte strings (format v1)."""
        return self.messages_from_indices(self.encode(features))

    def messages_from_indices(self, indices: torch.Tensor) -> list[bytes]:
        """Serialize [N, n_q, H, W] codes made by this codec: one message per agent."""
        fingerprint = self.fingerprint()
        return [
            encode_message(Message(self.quantizer.codebook_size, self.reduced_channels, fingerprint, agent))
            for agent in indices.cpu().numpy()
        ]

    def parse(self, data: bytes) -> Message:
        """Decode and check one message against this codec's codebooks.

        Raises:
            MessageError: malformed message (see :func:`decode_message`).
            CodebookMismatchError: made with other codebooks.
            InconsistentMessageError: K, n_q or dim differ from this codec.
        """
        message = decode_message(data)
        quantizer = self.quantizer
        expected = (quantizer.codebook_size, quantizer.num_stages, quantizer.dim)
        received = (message.codebook_size, message.num_stages, message.dim)
        if received != expected:
            raise InconsistentMessageError(f"message has (K, n_q, dim) = {received}, codec has {expected}")
        own = self.fingerprint()
        if message.fingerprint != own:
            raise CodebookMismatchError(expected=own, received=message.fingerprint)
        return message

    @torch.no_grad()
    def decompress(self, messages: Sequence[bytes]) -> torch.Tensor:
        """Messages of one frame (same H x W) -> [N, C, H, W] features, decoded as one batch."""
        if not messages:
            raise MessageError("no messages to decompress")
        parsed = [self.parse(data) for data in messages]
        sizes = {(m.height, m.width) for m in parsed}
        if len(sizes) != 1:
            raise InconsistentMessageError(f"messages of one batch have different H x W: {sorted(sizes)}")
        indices = torch.from_numpy(np.stack([m.indices for m in parsed]))
        return self.decode(indices)

    # ------------------------------------------------------------------ deployment
    def export_codebooks(self, path: str, metadata: dict[str, str] | None = None) -> bytes:
        """Write the codebooks to a safetensors file; returns the fingerprint."""
        return save_codebooks(path, self.quantizer.codebooks.detach().cpu().numpy(), metadata)

    def import_codebooks(self, path: str) -> bytes:
        """Load codebooks exported by :meth:`export_codebooks`; returns their fingerprint."""
        loaded = load_codebooks(path)
        self.quantizer.load_codebooks_(torch.from_numpy(loaded.codebooks))
        return loaded.fingerprint
