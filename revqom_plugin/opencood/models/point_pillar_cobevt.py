"""CoBEVT (Xu et al., CoRL 2022) on a PointPillars backbone: ``PointPillarCoBEVT``.

OpenCOOD main's ``opencood/models/point_pillar_cobevt.py`` interface for OpenCOOD
installs that lack it (opencoodx 0.1.19): same ``model.args`` keys, batch keys, output
keys, parameter names and ``compression`` / ``naive_compressor`` / ``backbone_fix``
behaviour. The per-agent layers are the installed OpenCOOD's own; the fusion is this
package's :class:`~revqom_plugin.fusion.swap_fusion_modules.SwapFusionEncoder`.

Data flow (N = sum(record_len) agents in the batch, B samples, L = ``max_cav``)::

    processed_lidar -> PillarVFE -> PointPillarScatter   [N, 64, H, W]
      -> BaseBEVBackbone                                  [N, 384, H/2, W/2]
      -> shrink_conv (shrink_header)                      [N, C, H/4, W/4]
      -> naive_compressor (if compression; ReVQom's slot)  same shape, every agent
      -> regroup(record_len, max_cav)                     [B, L, C, h, w] + mask [B, L]
      -> SwapFusionEncoder (fax_fusion)                   [B, C, h, w]
      -> cls_head / reg_head                              psm [B, A, h, w], rm [B, 7A, h, w]
"""

from __future__ import annotations

from typing import Any

import torch
from torch import nn

from ...fusion.swap_fusion_modules import SwapFusionEncoder
from .pillar_base import PillarAgentModel, regroup


class PointPillarCoBEVT(PillarAgentModel):
    """CoBEVT intermediate fusion (``model.core_method: point_pillar_cobevt``).

    Args (``model.args``): ``max_cav``, ``voxel_size``, ``lidar_range``, ``anchor_number``,
        ``pillar_vfe``, ``point_pillar_scatter``, ``base_bev_backbone``, optional
        ``shrink_header``, ``compression`` (0 = none, else NaiveCompressor's channel
        ratio), ``backbone_fix``, ``fax_fusion`` (see :class:`SwapFusionEncoder`).

    Forward: ``data_dict`` with ``processed_lidar`` {``voxel_features`` [M, P, 4],
    ``voxel_coords`` [M, 4] (agent, z, y, x), ``voxel_num_points`` [M]} and
    ``record_len`` [B] -> {``psm``: [B, anchor_number, h, w], ``rm``: [B, 7 * anchor_number, h, w]}.
    Main also reads ``spatial_correction_matrix`` without using it; it is not needed here.
    """

    def __init__(self, args: dict[str, Any]) -> None:
        super().__init__()
        channels = self.build_agent_layers(args)

        fax = args["fax_fusion"]
        if int(fax["input_dim"]) != channels:
            raise ValueError(f"fax_fusion.input_dim is {fax['input_dim']} but the fused feature maps have "
                             f"{channels} channels (shrink_header.dim[-1], else sum(num_upsample_filter))")
        if int(fax["agent_size"]) < self.max_cav:
            raise ValueError(f"fax_fusion.agent_size {fax['agent_size']} is smaller than max_cav {self.max_cav}")

        self.fusion_net = SwapFusionEncoder(fax)
        self.cls_head = nn.Conv2d(channels, args["anchor_number"], kernel_size=1)
        self.reg_head = nn.Conv2d(channels, 7 * args["anchor_number"], kernel_size=1)

        if args.get("backbone_fix", False):
            self.backbone_fix()

    def forward(self, data_dict: dict[str, Any]) -> dict[str, torch.Tensor]:
        _, features = self.agent_features(data_dict)
        grouped, mask = regroup(self.compress(features), data_dict["record_len"], self.max_cav)
        fused = self.fusion_net(grouped, mask)
        return {"psm": self.cls_head(fused), "rm": self.reg_head(fused)}
