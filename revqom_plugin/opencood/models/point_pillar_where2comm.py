"""Where2comm with a PointPillar backbone: OpenCOOD main's ``point_pillar_where2comm``.

Our implementation for installs whose OpenCOOD lacks it (opencoodx 0.1.19); registered
as ``opencood.models.point_pillar_where2comm`` by :mod:`revqom_plugin.opencood.models`.
Same class name, hypes keys (``model.args``), batch keys and output keys as main:

* batch: ``processed_lidar.{voxel_features, voxel_coords, voxel_num_points}``,
  ``record_len`` [B], ``pairwise_t_matrix`` [B, max_cav, max_cav, 4, 4];
* output: ``psm`` [B, anchors, H, W], ``rm`` [B, 7 * anchors, H, W], ``com`` (0-dim
  tensor, the communication rate, see
  :mod:`~revqom_plugin.opencood.models.fuse_modules.where2comm_attn`), plus
  ``comm_masks`` [sum(record_len), 1, H, W] (ours: the 0/1 masks multiplied into the
  features at the ``psm`` resolution, ego rows all ones; detached).

Pipeline per agent: PillarVFE -> PointPillarScatter -> BaseBEVBackbone -> shrink_conv ->
``psm_single = cls_head(.)`` (confidence source, before compression) -> compressor
(``self.naive_compressor`` when ``self.compression``, every agent, ego included) ->
Where2comm fusion -> heads. With ``multi_scale`` the fusion re-runs the backbone blocks on
the scattered pillars and the compressed map is not used by fusion (in main it is
computed and discarded; here the compressor is skipped, with a warning).
"""

from __future__ import annotations

import warnings

from torch import nn

from revqom_plugin.opencood.compat import apply_compat_shims

apply_compat_shims()

from opencood.models.sub_modules.base_bev_backbone import BaseBEVBackbone  # noqa: E402
from opencood.models.sub_modules.downsample_conv import DownsampleConv  # noqa: E402
from opencood.models.sub_modules.naive_compress import NaiveCompressor  # noqa: E402
from opencood.models.sub_modules.pillar_vfe import PillarVFE  # noqa: E402
from opencood.models.sub_modules.point_pillar_scatter import PointPillarScatter  # noqa: E402

from .fuse_modules.where2comm_attn import Where2comm  # noqa: E402


class PointPillarWhere2comm(nn.Module):
    """PointPillar + Where2comm (``model.core_method: point_pillar_where2comm``).

    Args (``model.args``): ``voxel_size``, ``lidar_range``, ``anchor_number``, ``max_cav``,
    ``pillar_vfe``, ``point_pillar_scatter``, ``base_bev_backbone``, ``shrink_header``
    (optional), ``head_dim`` (default: the shrink output or the backbone output),
    ``compression`` (a NaiveCompressor ratio, 0 for none; ReVQom is attached by
    :func:`revqom_plugin.opencood.builder.build_model`), ``backbone_fix``,
    ``where2comm_fusion``.
    """

    def __init__(self, args: dict) -> None:
        super().__init__()
        self.max_cav = args["max_cav"]
        self.pillar_vfe = PillarVFE(args["pillar_vfe"], num_point_features=4, voxel_size=args["voxel_size"],
                                    point_cloud_range=args["lidar_range"])
        self.scatter = PointPillarScatter(args["point_pillar_scatter"])
        self.backbone = BaseBEVBackbone(args["base_bev_backbone"], 64)

        self.shrink_flag = "shrink_header" in args
        if self.shrink_flag:
            self.shrink_conv = DownsampleConv(args["shrink_header"])
            default_dim = int(args["shrink_header"]["dim"][-1])
        else:
            default_dim = int(self.backbone.num_bev_features)

        compression = args.get("compression", 0)
        if isinstance(compression, str):
            raise ValueError(f"compression: {compression!r} is not a NaiveCompressor ratio; "
                             "build models with `compression: revqom` through revqom_plugin.opencood.builder.build_model")
        self.compression = bool(compression)
        if self.compression:
            self.naive_compressor = NaiveCompressor(256, compression)

        fusion_args = args["where2comm_fusion"]
        self.fusion_net = Where2comm(fusion_args)
        self.multi_scale = bool(fusion_args.get("multi_scale", False))

        head_dim = int(args.get("head_dim", default_dim))
        self.cls_head = nn.Conv2d(head_dim, args["anchor_number"], kernel_size=1)
        self.reg_head = nn.Conv2d(head_dim, 7 * args["anchor_number"], kernel_size=1)
        self._warned_unused_compression = False

        if args.get("backbone_fix", False):
            self.backbone_fix()

    def backbone_fix(self) -> None:
        """Freeze everything but the fusion (as main: VFE, scatter, backbone, compressor, shrink, heads)."""
        modules = [self.pillar_vfe, self.scatter, self.backbone, self.cls_head, self.reg_head]
        if self.compression:
            modules.append(self.naive_compressor)
        if self.shrink_flag:
            modules.append(self.shrink_conv)
        for module in modules:
            for parameter in module.parameters():
                parameter.requires_grad = False

    def forward(self, data_dict: dict) -> dict:
        """``data_dict``: OpenCOOD's ``batch['ego']``; returns ``psm``, ``rm``, ``com``, ``comm_masks``."""
        lidar = data_dict["processed_lidar"]
        record_len = data_dict["record_len"]
        batch_dict = {"voxel_features": lidar["voxel_features"], "voxel_coords": lidar["voxel_coords"],
                      "voxel_num_points": lidar["voxel_num_points"], "record_len": record_len}
        batch_dict = self.pillar_vfe(batch_dict)
        batch_dict = self.scatter(batch_dict)  # spatial_features [N, 64, H0, W0]
        batch_dict = self.backbone(batch_dict)  # spatial_features_2d [N, 384, H0/2, W0/2]

        features = batch_dict["spatial_features_2d"]
        if self.shrink_flag:
            features = self.shrink_conv(features)
        psm_single = self.cls_head(features)

        if self.multi_scale:
            if self.compression and not self._warned_unused_compression:
                warnings.warn("Where2comm multi_scale fuses the backbone levels, not the compressed map: "
                              "compression has no effect (as in OpenCOOD main); use multi_scale: false",
                              stacklevel=2)
                self._warned_unused_compression = True
            fused, rate = self.fusion_net(batch_dict["spatial_features"], psm_single, record_len,
                                          data_dict.get("pairwise_t_matrix"), self.backbone)
            if self.shrink_flag:
                fused = self.shrink_conv(fused)
        else:
            if self.compression:
                features = self.naive_compressor(features)  # every agent, the ego too
            fused, rate = self.fusion_net(features, psm_single, record_len, data_dict.get("pairwise_t_matrix"))

        return {"psm": self.cls_head(fused), "rm": self.reg_head(fused), "com": rate,
                "comm_masks": self.fusion_net.last.masks}

