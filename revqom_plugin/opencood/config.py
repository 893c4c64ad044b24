"""The ``revqom:`` block of a hypes file: defaults, validation, and the resolved form."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from typing import Any

from ..codec import NORMALIZATIONS, ReVQomCodec
from ..errors import UserError

COMPRESSION_KEY = "compression"
COMPRESSION_VALUE = "revqom"
BLOCK_KEY = "revqom"


class ReVQomConfigError(UserError, ValueError):
    """A `compression: revqom` hypes file has an unknown key or an invalid value."""


@dataclass(frozen=True)
class ReVQomSettings:
    """Options of the ``model.args.revqom`` block (all optional).

    Attributes:
        channel_reduction_ratio: C_rr; C_r = C / C_rr for each compressed feature map.
        codebook_size: K per stage, a power of two (2..65536).
        num_stages: n_q.
        ema_alpha: weight of the new value in the codebook EMA (decay = 1 - alpha).
        beta_commit: commitment loss weight.
        lambda_ortho: orthogonality loss weight.
        recon_weight: weight of the relative feature reconstruction loss
            ``||F_hat - sg[F]||^2 / ||F||^2`` (not in the paper; 0 gives the paper's losses).
        groups: GroupNorm groups (None: gcd(C_r, 4)).
        normalization: the codec's two C_r-channel norms: ``group`` (the paper's GroupNorm,
            statistics over each map) or ``batch`` (BatchNorm, running statistics in
            evaluation: each pixel coded on a fixed scale). Not in the paper.
        decoder_kernel_size: kernel of the receiver's post-affine conv, odd (1: the paper's
            1x1; 3: each pixel's reconstruction sees its neighbours' codes). Not in the paper.
        kmeans_init: k-means initialisation of the codebooks on the first training batch.
        lstsq_init: least-squares fit of the decoder's output conv on that batch, so the
            reconstruction starts at the features' scale (None: same as kmeans_init).
        dead_code_threshold: revive codes whose EMA count (vectors per batch) falls below it.
        wire_in_eval: in eval mode, features go through real serialized messages
            (compress -> bytes -> decompress) and the byte counts are recorded.
        quantizer_dropout: probability that a training batch uses only a random stage
            prefix (1..n_q), so that every prefix decodes to a usable feature and a sender
            may send fewer stages (adaptive bitrate). 0 disables it (the paper).
        codec_warmup_steps: the first N training steps of a run (``revqom-train``'s global
            step, counted from the run's start) update only the codecs' parameters; the
            inherited network's gradients are dropped (its BatchNorm statistics still
            follow the batches), so that the fusion and heads are not trained on what an
            untrained codec reconstructs. 0 (default) trains everything from the first
            step, as the paper does. Not in the paper.
        keep_ego_features: each sample's ego fuses its own raw features; only the
            collaborators' maps are replaced by their reconstruction, in training and in
            evaluation (a receiver has its own features; nothing on the wire changes).
            False (default) reconstructs the ego's map too, as the paper does.
        freeze_network: only the codecs train. Every parameter outside them is frozen and
            every module that holds no codec stays in eval mode while training (BatchNorm
            statistics fixed, no dropout), so the network is exactly the one the run starts
            from (``--init_from``) and the codec is fitted to a network trained on raw
            features, not the network to the codec. False (default) trains everything, as
            the paper does. Not in the paper.
    """

    channel_reduction_ratio: int = 16
    codebook_size: int = 64
    num_stages: int = 3
    ema_alpha: float = 0.8
    beta_commit: float = 0.05
    lambda_ortho: float = 1e-4
    recon_weight: float = 1.0
    groups: int | None = None
    normalization: str = "group"
    decoder_kernel_size: int = 1
    kmeans_init: bool = True
    lstsq_init: bool | None = None
    dead_code_threshold: float = 1.0
    wire_in_eval: bool = True
    quantizer_dropout: float = 0.0
    keep_ego_features: bool = False
    codec_warmup_steps: int = 0
    freeze_network: bool = False

    @classmethod
    def from_block(cls, block: Any) -> ReVQomSettings:
        """Validate a ``revqom:`` mapping (None or {} gives the defaults)."""
        if block is None:
            block = {}
        if not isinstance(block, dict):
            raise ReVQomConfigError(f"model.args.{BLOCK_KEY} must be a mapping, got {type(block).__name__}")
        known = {f.name: f for f in fields(cls)}
        for key in block:
            if key not in known:
                raise ReVQomConfigError(
                    f"unknown key model.args.{BLOCK_KEY}.{key}; known keys: {', '.join(sorted(known))}"
                )
        values = {key: _check_type(key, value, known[key].type) for key, value in block.items()}
        settings = cls(**values)
        settings._check_values()
        return settings

    def _check_values(self) -> None:
        def fail(key: str, why: str) -> None:
            raise ReVQomConfigError(f"model.args.{BLOCK_KEY}.{key} = {getattr(self, key)!r}: {why}")

        k = self.codebook_size
        if k < 2 or k > 65536 or k & (k - 1):
            fail("codebook_size", "must be a power of two in 2..65536")
        if not 1 <= self.num_stages <= 255:
            fail("num_stages", "must be in 1..255")
        if self.channel_reduction_ratio < 1:
            fail("channel_reduction_ratio", "must be >= 1")
        if not 0.0 < self.ema_alpha <= 1.0:
            fail("ema_alpha", "must be in (0, 1]")
        if not 0.0 <= self.quantizer_dropout <= 1.0:
            fail("quantizer_dropout", "must be in [0, 1]")
        for key in ("beta_commit", "lambda_ortho", "recon_weight", "dead_code_threshold"):
            if getattr(self, key) < 0 or not math.isfinite(getattr(self, key)):
                fail(key, "must be a finite number >= 0")
        if self.groups is not None and self.groups < 1:
            fail("groups", "must be >= 1")
        if self.codec_warmup_steps < 0:
            fail("codec_warmup_steps", "must be >= 0")
        if self.normalization not in NORMALIZATIONS:
            fail("normalization", f"must be one of {', '.join(NORMALIZATIONS)}")
        if self.decoder_kernel_size < 1 or self.decoder_kernel_size % 2 == 0:
            fail("decoder_kernel_size", "must be an odd number >= 1")
        if self.lstsq_init and not self.kmeans_init:
            fail("lstsq_init", "needs kmeans_init: true (it runs on the k-means batch)")

    def to_block(self) -> dict[str, Any]:
        """The resolved block, every option written out (as stored in config.yaml)."""
        return asdict(self)

    def make_codec(self, channels: int, where: str) -> ReVQomCodec:
        """A codec for a ``channels``-channel feature map; ``where`` names it in errors."""
        if channels % self.channel_reduction_ratio:
            raise ReVQomConfigError(
                f"model.args.{BLOCK_KEY}.channel_reduction_ratio = {self.channel_reduction_ratio} "
                f"does not divide the {channels} channels of {where}"
            )
        reduced = channels // self.channel_reduction_ratio
        if self.groups is not None and reduced % self.groups:
            raise ReVQomConfigError(
                f"model.args.{BLOCK_KEY}.groups = {self.groups} does not divide C_r = {reduced} at {where}"
            )
        return ReVQomCodec(
            channels=channels,
            reduction=self.channel_reduction_ratio,
            codebook_size=self.codebook_size,
            num_stages=self.num_stages,
            ema_alpha=self.ema_alpha,
            commit_weight=self.beta_commit,
            ortho_weight=self.lambda_ortho,
            recon_weight=self.recon_weight,
            groups=self.groups,
            normalization=self.normalization,
            decoder_kernel_size=self.decoder_kernel_size,
            kmeans_init=self.kmeans_init,
            lstsq_init=self.lstsq_init,
            dead_code_threshold=self.dead_code_threshold,
            quantizer_dropout=self.quantizer_dropout,
        )


def _check_type(key: str, value: Any, annotation: str) -> Any:
    """Coerce YAML scalars to the field's type, refusing anything that is not exact."""
    where = f"model.args.{BLOCK_KEY}.{key}"
    if "None" in annotation and value is None:
        return None
    if annotation.startswith("bool"):
        if not isinstance(value, bool):
            raise ReVQomConfigError(f"{where} must be true or false, got {value!r}")
        return value
    if annotation == "str":
        if not isinstance(value, str):
            raise ReVQomConfigError(f"{where} must be a string, got {value!r}")
        return value
    if annotation.startswith("int"):
        if isinstance(value, bool) or not isinstance(value, int):
            raise ReVQomConfigError(f"{where} must be an integer, got {value!r}")
        return value
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ReVQomConfigError(f"{where} must be a number, got {value!r}")
    return float(value)


def compression_locations(args: dict) -> list[dict]:
    """The mappings that may hold OpenCOOD's ``compression`` key: ``model.args`` and,
    for attentive fusion, ``model.args.base_bev_backbone``."""
    places = [args]
    if isinstance(args.get("base_bev_backbone"), dict):
        places.append(args["base_bev_backbone"])
    return [place for place in places if COMPRESSION_KEY in place]


def uses_revqom(hypes: dict) -> bool:
    """True when ``compression: revqom`` is set under ``model.args`` (or its base_bev_backbone).

    Raises:
        ReVQomConfigError: ``compression`` is another string (OpenCOOD takes a number).
    """
    args = hypes.get("model", {}).get("args", {}) or {}
    found = False
    for place in compression_locations(args):
        value = place[COMPRESSION_KEY]
        if isinstance(value, str):
            if value != COMPRESSION_VALUE:
                raise ReVQomConfigError(
                    f"compression: {value!r} is not understood; use a number (OpenCOOD) or '{COMPRESSION_VALUE}'"
                )
            found = True
    if not found and BLOCK_KEY in args:
        raise ReVQomConfigError(f"model.args.{BLOCK_KEY} is set but model.args.{COMPRESSION_KEY} is not 'revqom'")
    return found


def revqom_settings(hypes: dict) -> ReVQomSettings | None:
    """The validated settings of a hypes dict with `compression: revqom`, None without the codec.

    Parse once, at an entry point, and pass the result down.

    Raises:
        ReVQomConfigError: a bad ``revqom`` block, or ``compression`` is another string.
    """
    if not uses_revqom(hypes):
        return None
    return ReVQomSettings.from_block(hypes["model"]["args"].get(BLOCK_KEY))
