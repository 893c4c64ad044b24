"""V2X-ViT fusion (Xu et al., ECCV 2022): the ``transformer`` block of ``point_pillar_transformer``.

Input: every agent's BEV features with the 3 prior-encoding channels appended,
[B, L, H, W, C+3], agent 0 being the ego, plus the agent mask [B, L] and the
``spatial_correction_matrix`` [B, L, 4, 4]. Output: the fused ego map [B, H, W, C].

One encoder (:class:`V2XTEncoder`) does, in OpenCOOD main's order:

1. delay-aware temporal encoding (:class:`RTE`): a sinusoid of each agent's time delay,
   through a linear map, added to its features;
2. spatial-temporal correction (:class:`STTF`): every collaborator's map is warped with
   its correction matrix (the ego's pose change during the delay) by an affine sampling
   grid; identity matrices leave the map untouched, and a field-of-view mask records
   which pixels of each warped map hold data;
3. ``depth`` times: :class:`V2XFusionBlock` (``num_blocks`` x [heterogeneous multi-agent
   self-attention, multi-scale window attention], each pre-norm and residual), then a
   pre-norm residual feed-forward.

Padding agents (mask 0) and pixels outside a collaborator's warped field of view never
serve as keys in the agent attention, and window attention, split attention, the
temporal encoding and the feed-forward act on each agent alone, so they cannot change
the ego output. Same hypes keys as OpenCOOD main's
``opencood/models/fuse_modules/v2xvit_basic.py`` (``transformer.encoder``), and the same
state-dict keys, shapes and order (checked against lists taken from main in
tests/test_main_parameter_names.py), so checkpoints load either way. That includes
main's ``prior_feed`` (a Linear C+3 -> C that main builds and never uses, nor do we) and
the delay table ``rte.emb.emb.weight`` (kept fixed here, see :class:`RelTemporalEncoding`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

from .swap_fusion_modules import FeedForward

from .hmsa import CavAttention, HGTCavAttention
from .mswin import PyramidWindowAttention, check_window_divisible

__all__ = [
    "FeedForward",
    "PreNorm",
    "RTE",
    "RelTemporalEncoding",
    "STTF",
    "V2XFusionBlock",
    "V2XTEncoder",
    "V2XTransformer",
    "correction_to_pixel_affine",
    "warp_affine",
]

#: channels of ``prior_encoding``: (velocity, time delay, infrastructure flag)
PRIOR_CHANNELS = 3


class PreNorm(nn.Module):
    """``fn(LayerNorm(x), **kwargs)`` over the last dimension (the residual is added by the caller)."""

    def __init__(self, dim: int, fn: nn.Module) -> None:
        super().__init__()
        self.norm = nn.LayerNorm(dim)
        self.fn = fn

    def forward(self, x: torch.Tensor, **kwargs: Any) -> torch.Tensor:
        return self.fn(self.norm(x), **kwargs)


# --------------------------------------------------------------------------------------
# spatial-temporal correction
# --------------------------------------------------------------------------------------


def _is_identity(matrices: torch.Tensor) -> torch.Tensor:
    """[N, 4, 4] -> [N] bool: no planar rotation and no planar translation."""
    eye = torch.eye(2, dtype=matrices.dtype, device=matrices.device)
    return (matrices[:, :2, :2] == eye).all(-1).all(-1) & (matrices[:, :2, 3] == 0).all(-1)


def correction_to_pixel_affine(matrices: torch.Tensor, pixel_size: Sequence[float]) -> torch.Tensor:
    """Planar part of 4x4 corrections as affine maps of BEV pixel offsets from the map centre.

    OpenCOOD's BEV maps have x along W (columns) and y along H (rows), both increasing with
    the index. A point at metric offset ``p`` (from the map centre) moves to ``R p + t``;
    in pixel offsets ``u = p / s``: ``u' = S^-1 R S u + t / s`` with ``S = diag(s_x, s_y)``.

    Args:
        matrices: [N, 4, 4] (only rows/columns x, y and the translation are used).
        pixel_size: metres per feature-map pixel (s_x, s_y) = voxel size x downsample rate.

    Returns:
        [N, 2, 3] (linear part | translation in pixels), float32 or float64.
    """
    m = matrices if matrices.dtype in (torch.float32, torch.float64) else matrices.float()
    scale = torch.tensor([float(pixel_size[0]), float(pixel_size[1])], dtype=m.dtype, device=m.device)
    linear = m[:, :2, :2] * scale[None, None, :] / scale[None, :, None]
    shift = m[:, :2, 3] / scale
    return torch.cat([linear, shift[..., None]], dim=-1)


def warp_affine(features: torch.Tensor, pixel_affine: torch.Tensor, mode: str = "bilinear") -> torch.Tensor:
    """Move features by a pixel affine map about the map centre: ``out[A u] = in[u]``.

    Args:
        features: [N, C, H, W].
        pixel_affine: [N, 2, 3] from :func:`correction_to_pixel_affine`, acting on
            (column, row) offsets from the centre ((W-1)/2, (H-1)/2).
        mode: ``grid_sample`` interpolation; pixels with no source are zeros.

    Returns:
        [N, C, H, W].
    """
    n, c, h, w = features.shape
    a = pixel_affine.to(torch.float64 if features.dtype == torch.float64 else torch.float32)
    inverse = torch.linalg.inv(a[:, :, :2])  # output offset -> input offset
    # normalised coordinates (align_corners=False): offset = n * (W/2, H/2)
    half = torch.tensor([w / 2.0, h / 2.0], dtype=a.dtype, device=a.device)
    theta_linear = inverse * half[None, None, :] / half[None, :, None]
    theta_shift = -(inverse @ a[:, :, 2:]).squeeze(-1) / half
    theta = torch.cat([theta_linear, theta_shift[..., None]], dim=-1)
    grid = F.affine_grid(theta, [n, c, h, w], align_corners=False).to(features.dtype)
    return F.grid_sample(features, grid, mode=mode, padding_mode="zeros", align_corners=False)


class STTF(nn.Module):
    """Spatial-temporal transformation: warp collaborators' maps into the ego's current frame.

    Args:
        args: ``sttf`` hypes block: ``voxel_size`` (metres; x and y are used) and
            ``downsample_rate`` (feature-map stride in voxels).
    """

    def __init__(self, args: Mapping[str, Any]) -> None:
        super().__init__()
        voxel = args["voxel_size"]
        rate = float(args["downsample_rate"])
        self.pixel_size = (float(voxel[0]) * rate, float(voxel[1]) * rate)

    def _warp(self, maps: torch.Tensor, matrices: torch.Tensor, mode: str) -> torch.Tensor:
        """maps [N, C, H, W], matrices [N, 4, 4]; identity matrices are skipped (exact)."""
        moving = ~_is_identity(matrices)
        if not bool(moving.any()):
            return maps
        index = moving.nonzero().squeeze(1)
        warped = warp_affine(maps[index], correction_to_pixel_affine(matrices[index], self.pixel_size), mode)
        return maps.index_copy(0, index, warped)

    def forward(self, x: torch.Tensor, mask: torch.Tensor, spatial_correction_matrix: torch.Tensor) -> torch.Tensor:
        """x: [B, L, H, W, C]; spatial_correction_matrix: [B, L, 4, 4] -> x warped.

        The ego (agent 0) is never warped; ``mask`` is unused (OpenCOOD main's signature).
        """
        b, l, h, w, c = x.shape
        if l == 1:
            return x
        collab = x[:, 1:].reshape(b * (l - 1), h, w, c).permute(0, 3, 1, 2)
        matrices = spatial_correction_matrix[:, 1:].reshape(-1, 4, 4)
        collab = self._warp(collab, matrices, "bilinear").permute(0, 2, 3, 1).reshape(b, l - 1, h, w, c)
        return torch.cat([x[:, :1], collab], dim=1)

    def roi_mask(self, shape: Sequence[int], mask: torch.Tensor,
                 spatial_correction_matrix: torch.Tensor) -> torch.Tensor:
        """Which agents hold data at each pixel after warping.

        Args:
            shape: (B, L, H, W, C) of the features.
            mask: [B, L] agent mask.
            spatial_correction_matrix: [B, L, 4, 4].

        Returns:
            [B, H, W, L] bool: agent present and the pixel inside its warped map
            (the ego everywhere).
        """
        b, l, h, w = shape[:4]
        roi = torch.ones(b, l, h, w, dtype=torch.float32, device=mask.device)
        if l > 1:
            ones = roi[:, 1:].reshape(-1, 1, h, w)
            warped = self._warp(ones, spatial_correction_matrix[:, 1:].reshape(-1, 4, 4), "nearest")
            roi = torch.cat([roi[:, :1], warped.view(b, l - 1, h, w)], dim=1)
        present = (roi > 0.5) & mask.bool()[:, :, None, None]
        return present.permute(0, 2, 3, 1)


# --------------------------------------------------------------------------------------
# delay-aware temporal encoding
# --------------------------------------------------------------------------------------


class RelTemporalEncoding(nn.Module):
    """Sinusoid table of time steps (``emb``, an ``nn.Embedding``), then a learned linear map.

    Names and shapes are OpenCOOD main's (``emb.weight`` [max_len, C], ``lin``). The table
    keeps its sinusoid values: its weight has ``requires_grad=False`` (main means to freeze
    it, but sets the flag on the module, so main trains it). A table loaded from a state
    dict is used as loaded.

    Args:
        dim: channels C.
        RTE_ratio: table steps per unit of time delay (2: delays in 100 ms frames, table
            steps of 50 ms).
        max_len: table length; larger indices are clamped to ``max_len - 1``.
    """

    def __init__(self, dim: int, RTE_ratio: float = 2, max_len: int = 100) -> None:  # noqa: N803 (hypes name)
        super().__init__()
        steps = torch.arange(max_len, dtype=torch.float32)[:, None]
        freqs = torch.exp(torch.arange(0, dim, 2, dtype=torch.float32) * (-math.log(10000.0) / dim))
        table = torch.zeros(max_len, dim)
        table[:, 0::2] = torch.sin(steps * freqs) / math.sqrt(dim)
        table[:, 1::2] = torch.cos(steps * freqs)[:, : dim // 2] / math.sqrt(dim)
        self.RTE_ratio = RTE_ratio
        self.max_len = max_len
        self.emb = nn.Embedding(max_len, dim)
        with torch.no_grad():
            self.emb.weight.copy_(table)
        self.emb.weight.requires_grad_(False)
        self.lin = nn.Linear(dim, dim)

    @property
    def table(self) -> torch.Tensor:
        """[max_len, C] the sinusoid table (``emb.weight``)."""
        return self.emb.weight

    def index(self, time_delay: torch.Tensor) -> torch.Tensor:
        """Table index of a time delay: round(delay x RTE_ratio), clamped to the table."""
        return torch.round(time_delay.float() * self.RTE_ratio).long().clamp(0, self.max_len - 1)

    def forward(self, time_delay: torch.Tensor) -> torch.Tensor:
        """time_delay: [...] -> encoding [..., C]."""
        return self.lin(self.emb(self.index(time_delay)))


class RTE(nn.Module):
    """Add each agent's delay encoding to all its pixels: x [B, L, H, W, C], dt [B, L] -> x."""

    def __init__(self, dim: int, RTE_ratio: float = 2) -> None:  # noqa: N803 (hypes name)
        super().__init__()
        self.RTE_ratio = RTE_ratio
        self.emb = RelTemporalEncoding(dim, RTE_ratio)

    def forward(self, x: torch.Tensor, time_delay: torch.Tensor) -> torch.Tensor:
        return x + self.emb(time_delay).to(x.dtype)[:, :, None, None, :]


# --------------------------------------------------------------------------------------
# encoder
# --------------------------------------------------------------------------------------


class V2XFusionBlock(nn.Module):
    """``num_blocks`` x (agent attention, then multi-scale window attention), both residual.

    Args:
        num_blocks: repeats.
        cav_att_config: ``dim``, ``heads``, ``dim_head``, ``dropout``, ``use_hetero``
            (True: :class:`HGTCavAttention`; False: :class:`CavAttention`, homogeneous).
        pwindow_config: ``dim``, ``heads``, ``dim_head``, ``dropout``, ``window_size``,
            ``relative_pos_embedding``, ``fusion_method``.
    """

    def __init__(self, num_blocks: int, cav_att_config: Mapping[str, Any], pwindow_config: Mapping[str, Any]) -> None:
        super().__init__()
        dim = int(cav_att_config["dim"])
        self.num_blocks = num_blocks
        self.layers = nn.ModuleList()
        for _ in range(num_blocks):
            heads, dim_head = int(cav_att_config["heads"]), int(cav_att_config["dim_head"])
            dropout = float(cav_att_config["dropout"])
            if cav_att_config.get("use_hetero", True):
                agent_attention: nn.Module = HGTCavAttention(dim, heads=heads, dim_head=dim_head, dropout=dropout)
            else:
                agent_attention = CavAttention(dim, heads=heads, dim_head=dim_head, dropout=dropout)
            window_attention = PyramidWindowAttention(
                dim, heads=pwindow_config["heads"], dim_heads=pwindow_config["dim_head"],
                dropout=float(pwindow_config["dropout"]), window_size=pwindow_config["window_size"],
                relative_pos_embedding=bool(pwindow_config.get("relative_pos_embedding", True)),
                fusion_method=pwindow_config.get("fusion_method", "split_attn"))
            self.layers.append(nn.ModuleList([PreNorm(dim, agent_attention), PreNorm(dim, window_attention)]))

    def forward(self, x: torch.Tensor, mask: torch.Tensor, prior_encoding: torch.Tensor) -> torch.Tensor:
        """x [B, L, H, W, C]; mask [B, H, W, L] bool; prior_encoding [B, L, 3] -> [B, L, H, W, C]."""
        for agent_attention, window_attention in self.layers:
            x = agent_attention(x, mask=mask, prior_encoding=prior_encoding) + x
            x = window_attention(x) + x
        return x


def _setting(primary: Mapping[str, Any], fallback: Mapping[str, Any], key: str, default: Any) -> Any:
    return primary.get(key, fallback.get(key, default))


class V2XTEncoder(nn.Module):
    """RTE, STTF, then ``depth`` x (V2XFusionBlock, feed-forward); see the module docstring.

    Args:
        args: the ``transformer.encoder`` hypes block.

    Raises:
        ValueError: ``cav_att_config.dim`` and ``pwindow_att_config.dim`` differ, or a
            required key is missing.
    """

    def __init__(self, args: Mapping[str, Any]) -> None:
        super().__init__()
        try:
            cav = args["cav_att_config"]
            pwindow = args["pwindow_att_config"]
            feed = args["feed_forward"]
            sttf = args["sttf"]
            depth, num_blocks = int(args["depth"]), int(args["num_blocks"])
        except KeyError as error:
            raise ValueError(f"transformer.encoder is missing the key {error.args[0]!r}") from None
        self.dim = int(cav["dim"])
        if int(pwindow.get("dim", self.dim)) != self.dim:
            raise ValueError(f"transformer.encoder: cav_att_config.dim ({self.dim}) and "
                             f"pwindow_att_config.dim ({pwindow['dim']}) must be equal")
        self.use_roi_mask = bool(args.get("use_roi_mask", True))
        self.use_RTE = bool(_setting(cav, args, "use_RTE", True))
        self.RTE_ratio = float(_setting(cav, args, "RTE_ratio", 2))
        self.window_sizes = [int(w) for w in pwindow["window_size"]]
        # registration order is main's, so state dicts list the same keys in the same order
        self.sttf = STTF(sttf)
        # main's ``prior_feed`` (C+3 -> C): built, never used in main's forward nor here
        self.prior_feed = nn.Linear(self.dim + PRIOR_CHANNELS, self.dim)
        self.layers = nn.ModuleList(
            nn.ModuleList([V2XFusionBlock(num_blocks, cav, pwindow),
                           PreNorm(self.dim, FeedForward(self.dim, int(feed["mlp_dim"]), float(feed["dropout"])))])
            for _ in range(depth)
        )
        self.rte = RTE(self.dim, self.RTE_ratio) if self.use_RTE else None

    def forward(self, x: torch.Tensor, mask: torch.Tensor, spatial_correction_matrix: torch.Tensor) -> torch.Tensor:
        """Encode all agents.

        Args:
            x: [B, L, H, W, C+3], the last 3 channels the prior encoding (velocity, time
                delay, infra flag), constant over H, W.
            mask: [B, L], 1 for real agents; agent 0 (the ego) must be real.
            spatial_correction_matrix: [B, L, 4, 4].

        Returns:
            [B, L, H, W, C].

        Raises:
            ValueError: wrong shapes, a missing ego, or H, W not divisible by every window size.
        """
        if x.dim() != 5 or x.shape[-1] != self.dim + PRIOR_CHANNELS:
            raise ValueError(f"V2X-ViT expects [B, L, H, W, {self.dim}+{PRIOR_CHANNELS}] features, "
                             f"got {list(x.shape)}")
        b, l, h, w, _ = x.shape
        if tuple(mask.shape) != (b, l) or tuple(spatial_correction_matrix.shape) != (b, l, 4, 4):
            raise ValueError(f"mask must be [B, L] = [{b}, {l}] and spatial_correction_matrix "
                             f"[{b}, {l}, 4, 4]; got {list(mask.shape)} and "
                             f"{list(spatial_correction_matrix.shape)}")
        check_window_divisible(h, w, self.window_sizes)
        mask = mask.bool()
        if not bool(mask[:, 0].all()):
            raise ValueError("agent 0 (the ego) must be present (mask 1) in every sample")
        # padding agents: neutral values, so that nothing they hold (even inf/NaN) can leak
        present = mask[:, :, None, None, None]
        zero = torch.zeros((), dtype=x.dtype, device=x.device)
        prior = torch.where(mask[..., None], x[:, :, 0, 0, -PRIOR_CHANNELS:], zero)
        features = torch.where(present, x[..., :-PRIOR_CHANNELS], zero)
        eye = torch.eye(4, dtype=spatial_correction_matrix.dtype, device=spatial_correction_matrix.device)
        correction = torch.where(mask[..., None, None], spatial_correction_matrix, eye)

        if self.rte is not None:
            features = self.rte(features, prior[..., 1])
        features = self.sttf(features, mask, correction)
        if self.use_roi_mask:
            key_mask = self.sttf.roi_mask(features.shape, mask, correction)
        else:
            key_mask = mask[:, None, None, :].expand(b, h, w, l)
        for fusion_block, feed_forward in self.layers:
            features = fusion_block(features, mask=key_mask, prior_encoding=prior)
            features = feed_forward(features) + features
        return features


class V2XTransformer(nn.Module):
    """V2X-ViT fusion: :class:`V2XTEncoder` and keep the ego's map.

    Args:
        args: the ``transformer`` hypes block (``{'encoder': {...}}``).
    """

    def __init__(self, args: Mapping[str, Any]) -> None:
        super().__init__()
        if "encoder" not in args:
            raise ValueError("the transformer hypes block needs an 'encoder' entry")
        self.encoder = V2XTEncoder(args["encoder"])

    def forward(self, x: torch.Tensor, mask: torch.Tensor, spatial_correction_matrix: torch.Tensor) -> torch.Tensor:
        """x [B, L, H, W, C+3], mask [B, L], spatial_correction_matrix [B, L, 4, 4] -> [B, H, W, C]."""
        return self.encoder(x, mask, spatial_correction_matrix)[:, 0]
