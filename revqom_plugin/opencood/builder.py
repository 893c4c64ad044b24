"""Build any OpenCOOD model with the ReVQom codec attached (`compression: revqom`).

:func:`build_model` is the API for any training loop (this package's tools, OpenCOOD's
own, a fork's). The stock model is built from a deep copy of the hypes with
``compression: 0``, then a codec is attached where OpenCOOD puts its own compressor:

* single-scale models (F-Cooper, V2VNet, CoBEVT, V2X-ViT, Where2comm single scale): the
  ``naive_compressor`` slot, right after ``shrink_conv`` and before fusion, applied to
  every agent (ego included) exactly as OpenCOOD's NaiveCompressor;
* attentive fusion (``point_pillar_intermediate``): one codec per scale, applied to the
  input of each ``backbone.fuse_modules[i]``; bandwidth is the sum over scales.

A forward hook adds ``revqom_losses`` (``commit``, ``ortho`` and, with ``recon_weight >
0``, ``recon``) to the model's output dict, and a pre-hook shares each batch's ego rows
with the slots. With ``backbone_fix: true`` the codecs are frozen (parameters and
codebooks), as OpenCOOD freezes its own compressor.
"""

from __future__ import annotations

import copy
from collections.abc import Callable

from torch import nn

from .config import (
    BLOCK_KEY,
    COMPRESSION_KEY,
    ReVQomConfigError,
    ReVQomSettings,
    compression_locations,
    revqom_settings,
)
from .models import resolve_model
from .models.pillar_base import feature_channels
from .slots import AddCodecOutputs, CodecSlot, CompressBeforeFusion, RawProbeSlot, ShareEgoRows, codec_slots, measuring_slots
from .stack import create_opencood_model

# An attacher places slots in a stock model: make_slot(channels, where) -> nn.Module.
SlotFactory = Callable[[int, str], nn.Module]
Attacher = Callable[[nn.Module, dict, SlotFactory], None]
_ATTACHERS: dict[str, Attacher] = {}

#: marker of "not given" for the settings argument (None means "no codec")
_PARSE = object()


def register_attacher(core_method: str) -> Callable[[Attacher], Attacher]:
    """Register how the codec attaches to models of ``model.core_method``."""

    def register(fn: Attacher) -> Attacher:
        _ATTACHERS[core_method] = fn
        return fn

    return register


def stock_hypes(hypes: dict) -> dict:
    """Deep copy with every ``compression`` set to 0 and the ``revqom`` block removed."""
    stock = copy.deepcopy(hypes)
    args = stock["model"]["args"]
    for place in compression_locations(args):
        place[COMPRESSION_KEY] = 0
    args.pop(BLOCK_KEY, None)
    return stock


def resolved_hypes(hypes: dict, settings: ReVQomSettings | None) -> dict:
    """Deep copy with the ``revqom`` block completed with every default (for config.yaml)."""
    resolved = copy.deepcopy(hypes)
    if settings is not None:
        resolved["model"]["args"][BLOCK_KEY] = settings.to_block()
    return resolved


def build_model(hypes: dict, settings: ReVQomSettings | None | object = _PARSE, probe_raw: bool = False) -> nn.Module:
    """``create_model`` for any hypes; with `compression: revqom` the codec is attached.

    Args:
        hypes: parsed hypes; not modified.
        settings: the hypes' :func:`~.config.revqom_settings` when the caller parsed them
            already (None: no codec); parsed here when not given.
        probe_raw: for an uncompressed intermediate-fusion model, put identity probes
            where the codec would sit, so raw bandwidth is measured at the same place
            (models without such a place are built unchanged).
    """
    if settings is _PARSE:
        settings = revqom_settings(hypes)
    core_method = hypes["model"]["core_method"]
    resolve_model(core_method)
    args = hypes["model"]["args"]
    attacher = _ATTACHERS.get(core_method, _attach_naive_compressor_slot)
    if settings is None:
        model = create_opencood_model(copy.deepcopy(hypes))
        if probe_raw and (core_method in _ATTACHERS or hasattr(model, "compression")):
            if not getattr(model, "compression", False):
                attacher(model, args, lambda channels, where: RawProbeSlot())
        _share_ego_rows(model)
        return model
    assert isinstance(settings, ReVQomSettings)
    model = create_opencood_model(stock_hypes(hypes))

    def make_slot(channels: int, where: str) -> nn.Module:
        return CodecSlot(settings.make_codec(channels, where), settings.wire_in_eval,
                         keep_ego_features=settings.keep_ego_features)

    attacher(model, args, make_slot)
    if args.get("backbone_fix"):
        for slot in codec_slots(model):
            slot.freeze()
    _share_ego_rows(model)
    model.register_forward_hook(AddCodecOutputs(codec_slots(model)))
    return model


def _share_ego_rows(model: nn.Module) -> None:
    slots = measuring_slots(model)
    if slots:
        model.register_forward_pre_hook(ShareEgoRows(slots))


def _attach_naive_compressor_slot(model: nn.Module, args: dict, make_slot: SlotFactory) -> None:
    if not hasattr(model, "compression"):
        raise ReVQomConfigError(
            f"{type(model).__name__} has no compression slot (no `self.compression` flag); "
            f"models with ReVQom support: those using OpenCOOD's naive_compressor and {sorted(_ATTACHERS)}"
        )
    channels = feature_channels(args)
    model.naive_compressor = make_slot(channels, f"{type(model).__name__} (naive_compressor slot)")
    model.compression = True


@register_attacher("point_pillar_intermediate")
def _attach_per_fusion_scale(model: nn.Module, args: dict, make_slot: SlotFactory) -> None:
    backbone = model.backbone
    channels = args["base_bev_backbone"]["num_filters"]
    slots = nn.ModuleList(
        make_slot(int(c), f"fuse_modules[{i}] ({c} channels)")
        for i, c in enumerate(channels[: len(backbone.fuse_modules)])
    )
    backbone.revqom_slots = slots
    for fuse, slot in zip(backbone.fuse_modules, slots):
        fuse.register_forward_pre_hook(CompressBeforeFusion(slot))
