"""V2X-ViT with a PointPillars backbone: OpenCOOD main's ``point_pillar_transformer``.

Registered as ``opencood.models.point_pillar_transformer`` by
:func:`revqom_plugin.opencood.models.resolve_model` when the installed OpenCOOD lacks it
(opencoodx 0.1.19 does), so ``create_model`` finds class :class:`PointPillarTransformer`
for ``model.core_method: point_pillar_transformer``. Same hypes keys (``model.args``),
batch keys, output keys and state-dict keys and shapes as OpenCOOD main, so main's
checkpoints load strictly (tests/test_main_parameter_names.py).

Per agent: PillarVFE -> PointPillarScatter -> BaseBEVBackbone -> ``shrink_conv`` ->
``naive_compressor`` (when ``self.compression``; the slot where ``compression: revqom``
puts the ReVQom codec, applied to every agent, ego included) -> :func:`regroup` to
[B, max_cav, C, H, W] -> prior encoding appended -> :class:`V2XTransformer` -> ego map
-> ``cls_head`` / ``reg_head``.

Batch keys: ``processed_lidar`` (``voxel_features``, ``voxel_coords``,
``voxel_num_points``), ``record_len`` [B], ``prior_encoding`` [B, max_cav, 3] =
(velocity / 30, time delay in frames, infrastructure flag) and
``spatial_correction_matrix`` [B, max_cav, 4, 4]. OpenCOOD main's
IntermediateFusionDataset provides the last two; opencoodx's does not, so when missing
they default to zeros (no delay, every agent a vehicle) and identities (no correction),
with a :class:`V2XInputsWarning` once per model.
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping
from typing import Any

import torch
from torch import nn

from ...fusion.v2xvit_basic import PRIOR_CHANNELS, V2XTransformer
from .pillar_base import PillarAgentModel, regroup

__all__ = ["PointPillarTransformer", "V2XInputsWarning", "regroup"]


class V2XInputsWarning(UserWarning):
    """A batch lacks ``prior_encoding`` or ``spatial_correction_matrix``; defaults are used."""


class PointPillarTransformer(PillarAgentModel):
    """V2X-ViT (PointPillars backbone, V2X-ViT fusion, anchor heads).

    Args:
        args: ``model.args`` of a ``point_pillar_transformer`` hypes file: ``max_cav``,
            ``voxel_size``, ``lidar_range``, ``anchor_number``, ``compression`` (a number,
            0 for none), ``backbone_fix``, ``pillar_vfe``, ``point_pillar_scatter``,
            ``base_bev_backbone``, ``shrink_header`` (optional), ``transformer.encoder``.

    Outputs of ``forward``: ``{'psm': [B, anchor_number, H, W], 'rm': [B, 7 * anchor_number, H, W]}``.
    """

    def __init__(self, args: Mapping[str, Any]) -> None:
        super().__init__()
        channels = self.build_agent_layers(args)

        self.fusion_net = V2XTransformer(args["transformer"])
        if self.fusion_net.encoder.dim != channels:
            raise ValueError(f"transformer.encoder.cav_att_config.dim ({self.fusion_net.encoder.dim}) must equal "
                             f"the feature channels after shrink_header ({channels})")
        anchors = int(args["anchor_number"])
        self.cls_head = nn.Conv2d(channels, anchors, kernel_size=1)
        self.reg_head = nn.Conv2d(channels, 7 * anchors, kernel_size=1)
        self._warned: set[str] = set()

        if args.get("backbone_fix", False):
            self.backbone_fix()

    def _warn_once(self, key: str, default: str) -> None:
        if key not in self._warned:
            self._warned.add(key)
            warnings.warn(
                f"the batch has no '{key}' (OpenCOOD main's IntermediateFusionDataset provides it, "
                f"opencoodx's does not); using {default}", V2XInputsWarning, stacklevel=3)

    def prior_and_correction(self, data_dict: Mapping[str, Any], batch_size: int,
                             device: torch.device) -> tuple[torch.Tensor, torch.Tensor]:
        """``prior_encoding`` [B, L, 3] and ``spatial_correction_matrix`` [B, L, 4, 4] (float32).

        Missing entries: zeros and identities, with a warning once per model. Entries with
        fewer than ``max_cav`` agents are padded (zeros / identities).

        Raises:
            ValueError: wrong batch size, more than ``max_cav`` agents, or wrong trailing shape.
        """
        prior = data_dict.get("prior_encoding")
        if prior is None:
            self._warn_once("prior_encoding", "zeros (no velocity, no time delay, every agent a vehicle)")
            prior = torch.zeros(batch_size, self.max_cav, PRIOR_CHANNELS, device=device)
        prior = self._check_and_pad("prior_encoding", torch.as_tensor(prior, device=device).float(),
                                    batch_size, (PRIOR_CHANNELS,), torch.zeros(PRIOR_CHANNELS, device=device))
        correction = data_dict.get("spatial_correction_matrix")
        if correction is None:
            self._warn_once("spatial_correction_matrix", "identity matrices (no spatial-temporal correction)")
            correction = torch.eye(4, device=device).expand(batch_size, self.max_cav, 4, 4)
        correction = torch.as_tensor(correction, device=device).float()
        correction = self._check_and_pad("spatial_correction_matrix", correction, batch_size, (4, 4),
                                         torch.eye(4, device=device))
        return prior, correction

    def _check_and_pad(self, key: str, value: torch.Tensor, batch_size: int, tail: tuple[int, ...],
                       fill: torch.Tensor) -> torch.Tensor:
        expected = f"[B={batch_size}, L<={self.max_cav}, {', '.join(map(str, tail))}]"
        if value.dim() != 2 + len(tail) or value.shape[0] != batch_size or tuple(value.shape[2:]) != tail \
                or value.shape[1] > self.max_cav:
            raise ValueError(f"{key} must be {expected}, got {list(value.shape)}")
        missing = self.max_cav - value.shape[1]
        if missing:
            value = torch.cat([value, fill.expand(batch_size, missing, *tail)], dim=1)
        return value

    def forward(self, data_dict: Mapping[str, Any]) -> dict[str, torch.Tensor]:
        _, features = self.agent_features(data_dict)  # [N, C, H, W], all agents
        features = self.compress(features)
        record_len = data_dict["record_len"]
        regrouped, mask = regroup(features, record_len, self.max_cav)  # [B, L, C, H, W], [B, L]
        b, l, _, h, w = regrouped.shape
        prior, correction = self.prior_and_correction(data_dict, b, features.device)
        prior_map = prior.to(regrouped.dtype)[:, :, None, None, :].expand(b, l, h, w, PRIOR_CHANNELS)
        x = torch.cat([regrouped.permute(0, 1, 3, 4, 2), prior_map], dim=-1)  # [B, L, H, W, C+3]
        fused = self.fusion_net(x, mask, correction).permute(0, 3, 1, 2)  # [B, C, H, W]
        return {"psm": self.cls_head(fused), "rm": self.reg_head(fused)}
