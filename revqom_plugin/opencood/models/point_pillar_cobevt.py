"""CoBEVT (Xu et al., CoRL 2022) on a PointPillars backbone: ``PointPillarCoBEVT``.

OpenCOOD main's ``opencood/models/point_pillar_cobevt.py`` interface for OpenCOOD
installs that lack it (opencoodx 0.1.19): same ``model.args`` keys, batch keys, output
keys, parameter names and ``compression`` / ``naive_compressor`` / ``backbone_fix``
behaviour. The per-agent layers are the installed OpenCOOD's own; the fusion is this
package's :class:`~.fuse_modules.swap_fusion_modules.SwapFusionEncoder`.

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

from revqom_plugin.opencood.compat import apply_compat_shims

from .fuse_modules.swap_fusion_modules import SwapFusionEncoder

apply_compat_shims()

from opencood.models.sub_modules.base_bev_backbone import BaseBEVBackbone  # noqa: E402
from opencood.models.sub_modules.downsample_conv import DownsampleConv  # noqa: E402
from opencood.models.sub_modules.naive_compress import NaiveCompressor  # noqa: E402
from opencood.models.sub_modules.pillar_vfe import PillarVFE  # noqa: E402
from opencood.models.sub_modules.point_pillar_scatter import PointPillarScatter  # noqa: E402


def regroup(features: torch.Tensor, record_len: torch.Tensor | list[int], max_len: int
            ) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-agent maps [N, C, H, W] -> [B, max_len, C, H, W] (zero padded) and mask [B, max_len].

    ``record_len`` [B] holds each sample's agent count (its agents are consecutive in
    ``features``, ego first). Written here because opencoodx's ``fuse_utils.regroup``
    does not pad (it reshapes with ``record_len[0]`` agents for every sample).
    """
    counts = [int(n) for n in (record_len.tolist() if torch.is_tensor(record_len) else record_len)]
    if sum(counts) != features.shape[0]:
        raise ValueError(f"record_len {counts} sums to {sum(counts)}, but there are {features.shape[0]} feature maps")
    if any(n < 1 or n > max_len for n in counts):
        raise ValueError(f"every record_len entry must be in 1..max_cav={max_len}; got {counts}")
    out = features.new_zeros((len(counts), max_len, *features.shape[1:]))
    mask = torch.zeros(len(counts), max_len, dtype=torch.long, device=features.device)
    start = 0
    for i, n in enumerate(counts):
        out[i, :n] = features[start:start + n]
        mask[i, :n] = 1
        start += n
    return out, mask


class PointPillarCoBEVT(nn.Module):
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
        self.max_cav = int(args["max_cav"])
        self.pillar_vfe = PillarVFE(args["pillar_vfe"], num_point_features=4, voxel_size=args["voxel_size"],
                                    point_cloud_range=args["lidar_range"])
        self.scatter = PointPillarScatter(args["point_pillar_scatter"])
        self.backbone = BaseBEVBackbone(args["base_bev_backbone"], 64)
        self.shrink_flag = "shrink_header" in args
        if self.shrink_flag:
            self.shrink_conv = DownsampleConv(args["shrink_header"])
            channels = int(args["shrink_header"]["dim"][-1])
        else:
            channels = int(sum(args["base_bev_backbone"]["num_upsample_filter"]))

        fax = args["fax_fusion"]
        if int(fax["input_dim"]) != channels:
            raise ValueError(f"fax_fusion.input_dim is {fax['input_dim']} but the fused feature maps have "
                             f"{channels} channels (shrink_header.dim[-1], else sum(num_upsample_filter))")
        if int(fax["agent_size"]) < self.max_cav:
            raise ValueError(f"fax_fusion.agent_size {fax['agent_size']} is smaller than max_cav {self.max_cav}")

        ratio = args.get("compression", 0)
        if isinstance(ratio, str) or ratio is None:
            raise ValueError(f"compression must be a number (NaiveCompressor ratio); got {ratio!r}. "
                             "`compression: revqom` is handled by revqom_plugin.opencood.builder.build_model")
        self.compression = False
        if ratio > 0:
            self.compression = True
            self.naive_compressor = NaiveCompressor(channels, int(ratio))

        self.fusion_net = SwapFusionEncoder(fax)
        self.cls_head = nn.Conv2d(channels, args["anchor_number"], kernel_size=1)
        self.reg_head = nn.Conv2d(channels, 7 * args["anchor_number"], kernel_size=1)

        if args.get("backbone_fix", False):
            self.backbone_fix()

    def backbone_fix(self) -> None:
        """Freeze everything but the fusion (as main: for fine-tuning the fusion only)."""
        frozen = [self.pillar_vfe, self.scatter, self.backbone, self.cls_head, self.reg_head]
        if self.compression:
            frozen.append(self.naive_compressor)
        if self.shrink_flag:
            frozen.append(self.shrink_conv)
        for module in frozen:
            for p in module.parameters():
                p.requires_grad = False

    def forward(self, data_dict: dict[str, Any]) -> dict[str, torch.Tensor]:
        lidar = data_dict["processed_lidar"]
        record_len = data_dict["record_len"]
        batch_dict = {"voxel_features": lidar["voxel_features"], "voxel_coords": lidar["voxel_coords"],
                      "voxel_num_points": lidar["voxel_num_points"], "record_len": record_len}
        batch_dict = self.pillar_vfe(batch_dict)
        batch_dict = self.scatter(batch_dict)
        batch_dict = self.backbone(batch_dict)
        features = batch_dict["spatial_features_2d"]
        if self.shrink_flag:
            features = self.shrink_conv(features)
        if self.compression:  # every agent, the ego included
            features = self.naive_compressor(features)
        grouped, mask = regroup(features, record_len, self.max_cav)
        fused = self.fusion_net(grouped, mask)
        return {"psm": self.cls_head(fused), "rm": self.reg_head(fused)}
