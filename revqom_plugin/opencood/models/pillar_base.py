"""The per-agent PointPillars layers shared by the provided intermediate-fusion models.

OpenCOOD main's CoBEVT, V2X-ViT and Where2comm models all run the same per-agent
pipeline (with main's attribute names, so checkpoints and ``backbone_fix`` line up)::

    processed_lidar -> pillar_vfe -> scatter     [N, 64, H, W]
      -> backbone (BaseBEVBackbone)              [N, sum(num_upsample_filter), H/2, W/2]
      -> shrink_conv (optional shrink_header)    [N, C, h, w]
      -> naive_compressor (if compression; ReVQom's slot), on every agent

The layers are the installed OpenCOOD's own.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

from revqom_plugin.opencood.shims import apply_compat_shims


def feature_channels(args: Mapping[str, Any]) -> int:
    """C of the per-agent map entering fusion: shrink_header's output, else the upsampled concat."""
    if "shrink_header" in args:
        return int(args["shrink_header"]["dim"][-1])
    return int(sum(args["base_bev_backbone"]["num_upsample_filter"]))


def regroup(features: torch.Tensor, record_len: torch.Tensor | Sequence[int],
            max_cav: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Split the stacked agents of a batch into samples, zero-padded to ``max_cav``.

    Written here because opencoodx's ``fuse_utils.regroup`` does not pad (it reshapes
    every sample with ``record_len[0]`` agents).

    Args:
        features: [sum(record_len), C, H, W], the agents of sample 0 first (ego first).
        record_len: [B] agents per sample.
        max_cav: L.

    Returns:
        ([B, L, C, H, W] features, [B, L] bool mask, True for real agents).

    Raises:
        ValueError: a sample has no agent or more than ``max_cav``, or the counts do not
            add up to the number of feature maps.
    """
    counts = [int(n) for n in (record_len.tolist() if torch.is_tensor(record_len) else record_len)]
    if any(n < 1 or n > max_cav for n in counts):
        raise ValueError(f"record_len {counts}: every sample needs 1..max_cav={max_cav} agents")
    if sum(counts) != features.shape[0]:
        raise ValueError(f"record_len {counts} adds up to {sum(counts)} agents but there are "
                         f"{features.shape[0]} feature maps")
    parts = torch.split(features, counts)
    padded = [F.pad(part, (0, 0, 0, 0, 0, 0, 0, max_cav - n)) for part, n in zip(parts, counts)]
    lengths = torch.tensor(counts, device=features.device)
    mask = torch.arange(max_cav, device=features.device)[None, :] < lengths[:, None]
    return torch.stack(padded, dim=0), mask


class PillarAgentModel(nn.Module):
    """Base of the provided models: builds and runs the per-agent layers.

    Subclasses call :meth:`build_agent_layers` in their constructor, then define
    ``fusion_net``, ``cls_head`` and ``reg_head``.
    """

    max_cav: int
    channels: int
    compression: bool
    shrink_flag: bool

    def build_agent_layers(self, args: Mapping[str, Any]) -> int:
        """Create ``pillar_vfe``, ``scatter``, ``backbone``, ``shrink_conv``, ``naive_compressor``.

        ``compression`` must be a number (OpenCOOD's NaiveCompressor ratio, 0 for none);
        `compression: revqom` is attached by :func:`revqom_plugin.opencood.builder.build_model`.

        Returns:
            C, the channels of the per-agent map entering fusion.
        """
        apply_compat_shims()
        from opencood.models.sub_modules.base_bev_backbone import BaseBEVBackbone
        from opencood.models.sub_modules.downsample_conv import DownsampleConv
        from opencood.models.sub_modules.naive_compress import NaiveCompressor
        from opencood.models.sub_modules.pillar_vfe import PillarVFE
        from opencood.models.sub_modules.point_pillar_scatter import PointPillarScatter

        self.max_cav = int(args["max_cav"])
        self.pillar_vfe = PillarVFE(args["pillar_vfe"], num_point_features=4, voxel_size=args["voxel_size"],
                                    point_cloud_range=args["lidar_range"])
        self.scatter = PointPillarScatter(args["point_pillar_scatter"])
        self.backbone = BaseBEVBackbone(args["base_bev_backbone"], int(args["point_pillar_scatter"]["num_features"]))
        self.shrink_flag = "shrink_header" in args
        if self.shrink_flag:
            self.shrink_conv = DownsampleConv(args["shrink_header"])
        self.channels = feature_channels(args)
        ratio = args.get("compression", 0)
        if isinstance(ratio, str) or ratio is None:
            raise ValueError(f"compression must be a number (NaiveCompressor ratio), got {ratio!r}; "
                             "`compression: revqom` is handled by revqom_plugin.opencood.builder.build_model")
        self.compression = ratio > 0
        if self.compression:
            self.naive_compressor = NaiveCompressor(self.channels, int(ratio))
        return self.channels

    def agent_features(self, data_dict: Mapping[str, Any]) -> tuple[dict, torch.Tensor]:
        """Run VFE, scatter, backbone and shrink: (OpenCOOD's batch_dict, [N, C, h, w])."""
        lidar = data_dict["processed_lidar"]
        batch_dict = {"voxel_features": lidar["voxel_features"], "voxel_coords": lidar["voxel_coords"],
                      "voxel_num_points": lidar["voxel_num_points"], "record_len": data_dict["record_len"]}
        batch_dict = self.backbone(self.scatter(self.pillar_vfe(batch_dict)))
        features = batch_dict["spatial_features_2d"]
        if self.shrink_flag:
            features = self.shrink_conv(features)
        return batch_dict, features

    def compress(self, features: torch.Tensor) -> torch.Tensor:
        """The compressor slot, on every agent (the ego too), as OpenCOOD does."""
        return self.naive_compressor(features) if self.compression else features

    def backbone_fix(self) -> None:
        """Freeze everything but the fusion (VFE, scatter, backbone, compressor, shrink, heads), as main."""
        frozen = [self.pillar_vfe, self.scatter, self.backbone, self.cls_head, self.reg_head]
        if self.compression:
            frozen.append(self.naive_compressor)
        if self.shrink_flag:
            frozen.append(self.shrink_conv)
        for module in frozen:
            for parameter in module.parameters():
                parameter.requires_grad = False
