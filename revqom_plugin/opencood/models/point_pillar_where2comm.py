"""Where2comm with a PointPillar backbone: OpenCOOD main's ``point_pillar_where2comm``.

Our implementation for installs whose OpenCOOD lacks it (opencoodx 0.1.19); registered
as ``opencood.models.point_pillar_where2comm`` by :mod:`revqom_plugin.opencood.models`.
Same class name, hypes keys (``model.args``), batch keys and output keys as main:

* batch: ``processed_lidar.{voxel_features, voxel_coords, voxel_num_points}``,
  ``record_len`` [B], ``pairwise_t_matrix`` [B, max_cav, max_cav, 4, 4];
* output: ``psm`` [B, anchors, H, W], ``rm`` [B, 7 * anchors, H, W], ``com`` (0-dim
  tensor, the communication rate, see
  :mod:`~revqom_plugin.fusion.where2comm_attn`), plus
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

from ...fusion.where2comm_attn import Where2comm
from .pillar_base import PillarAgentModel


class PointPillarWhere2comm(PillarAgentModel):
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
        default_dim = self.build_agent_layers(args)

        fusion_args = args["where2comm_fusion"]
        self.fusion_net = Where2comm(fusion_args)
        self.multi_scale = bool(fusion_args.get("multi_scale", False))

        head_dim = int(args.get("head_dim", default_dim))
        self.cls_head = nn.Conv2d(head_dim, args["anchor_number"], kernel_size=1)
        self.reg_head = nn.Conv2d(head_dim, 7 * args["anchor_number"], kernel_size=1)
        self._warned_unused_compression = False

        if args.get("backbone_fix", False):
            self.backbone_fix()

    def forward(self, data_dict: dict) -> dict:
        """``data_dict``: OpenCOOD's ``batch['ego']``; returns ``psm``, ``rm``, ``com``, ``comm_masks``."""
        record_len = data_dict["record_len"]
        batch_dict, features = self.agent_features(data_dict)  # features [N, C, h, w]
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
            features = self.compress(features)  # every agent, the ego too
            fused, rate = self.fusion_net(features, psm_single, record_len, data_dict.get("pairwise_t_matrix"))

        return {"psm": self.cls_head(fused), "rm": self.reg_head(fused), "com": rate,
                "comm_masks": self.fusion_net.last.masks}

