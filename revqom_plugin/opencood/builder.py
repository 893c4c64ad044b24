"""Build any OpenCOOD model with the ReVQom codec attached (`compression: revqom`).

:func:`build_model` is the API for any training loop (this package's tools, OpenCOOD's
own, a fork's). The stock model is built from a deep copy of the hypes with
``compression: 0``, then a codec is attached where OpenCOOD puts its own compressor:

* single-scale models (F-Cooper, V2VNet, CoBEVT, V2X-ViT, Where2comm single scale): the
  ``naive_compressor`` slot, right after ``shrink_conv`` and before fusion, applied to
  every agent (ego included) exactly as OpenCOOD's NaiveCompressor;
* attentive fusion (``point_pillar_intermediate``): one codec per scale, applied to the
  input of each ``backbone.fuse_modules[i]``; bandwidth is the sum over scales;
* Where2comm (``point_pillar_where2comm``, single or multi scale): one codec per fused
  scale, on the input of each ``fusion_net.fuse_modules`` (called once per sample, after
  Where2comm's selection): what the collaborators really send, the selected pixels only.

Any other model is refused (:data:`VERIFIED_MODELS`): the codec is attached only where a
test has shown that the model's fusion uses it (tests/test_codec_on_path.py: the task
loss reaches every codec parameter, and zeroing the codec's output changes the head's).

A forward hook adds ``revqom_losses`` (``commit``, ``ortho`` and, with ``recon_weight >
0``, ``recon``) to the model's output dict, and a pre-hook shares each batch's ego rows
with the slots. With ``backbone_fix: true`` the codecs are frozen (parameters and
codebooks), as OpenCOOD freezes its own compressor; with ``revqom.freeze_network: true``
the opposite: everything but the codecs is frozen (parameters, and the modes of the
modules that hold no codec, kept by :class:`~.slots.KeepNetworkInEval`).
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
from .slots import (AddCodecOutputs, CodecSlot, CompressBeforeFusion, KeepNetworkInEval, MeasureOutput, RawProbeSlot,
                    ShareEgoRows, codec_free_modules, codec_slots, measuring_slots, network_parameters)
from .stack import create_opencood_model

# An attacher places slots in a stock model: make_slot(channels, where[, sparse_input]) -> nn.Module.
SlotFactory = Callable[..., nn.Module]
Attacher = Callable[[nn.Module, dict, SlotFactory], None]
_ATTACHERS: dict[str, Attacher] = {}

#: marker of "not given" for the settings argument (None means "no codec")
_PARSE = object()

#: the ``model.core_method`` values whose fusion is tested to use the codec's output
VERIFIED_MODELS = ("point_pillar_intermediate", "point_pillar_fcooper", "point_pillar_v2vnet",
                   "point_pillar_cobevt", "point_pillar_transformer", "point_pillar_where2comm")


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
            if getattr(model, "compression", False) and hasattr(model, "naive_compressor"):
                _probe_opencood_autoencoder(model, feature_channels(args))
            elif not getattr(model, "compression", False):
                attacher(model, args, lambda channels, where, sparse_input=False: RawProbeSlot(sparse_input))
        _share_ego_rows(model)
        return model
    assert isinstance(settings, ReVQomSettings)
    if core_method not in VERIFIED_MODELS:
        raise ReVQomConfigError(
            f"compression: revqom is not verified for model.core_method {core_method!r}: nothing has shown that "
            "its fusion uses OpenCOOD's compressor slot (a fusion that bypasses it would silently send raw "
            f"features); supported: {', '.join(VERIFIED_MODELS)} (docs/architecture.md: adding a model)")
    if settings.freeze_network and args.get("backbone_fix"):
        raise ReVQomConfigError(f"model.args.{BLOCK_KEY}.freeze_network (train only the codec) and "
                                "model.args.backbone_fix (freeze the codec) together leave nothing to train")
    model = create_opencood_model(stock_hypes(hypes))

    def make_slot(channels: int, where: str, sparse_input: bool = False) -> nn.Module:
        return CodecSlot(settings.make_codec(channels, where), settings.wire_in_eval,
                         keep_ego_features=settings.keep_ego_features, sparse_input=sparse_input)

    attacher(model, args, make_slot)
    if args.get("backbone_fix"):
        for slot in codec_slots(model):
            slot.freeze()
    if settings.freeze_network:
        _freeze_network(model)
    _share_ego_rows(model)
    model.register_forward_hook(AddCodecOutputs(codec_slots(model)))
    return model


def _probe_opencood_autoencoder(model: nn.Module, channels: int) -> None:
    """Count what OpenCOOD's own ``NaiveCompressor`` (``compression: N``) would send: its
    encoder's output, C/N float32 channels per pixel, against ``channels`` (C) raw. The
    probe has no state, so the model's state dict is OpenCOOD's."""
    probe = RawProbeSlot(raw_channels=channels)
    model.autoencoder_probe = probe
    model.naive_compressor.encoder.register_forward_hook(MeasureOutput(probe))


def _freeze_network(model: nn.Module) -> None:
    """``freeze_network``: every parameter outside the codecs stops training, and the modules
    that hold no codec are put back in eval mode before each forward."""
    for parameter in network_parameters(model):
        parameter.requires_grad = False
    model.register_forward_pre_hook(KeepNetworkInEval(codec_free_modules(model)))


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


@register_attacher("point_pillar_where2comm")
def _attach_per_where2comm_scale(model: nn.Module, args: dict, make_slot: SlotFactory) -> None:
    """One codec per fused scale of Where2comm (one with ``multi_scale: false``), on what each
    collaborator sends: the input of ``fusion_net.fuse_modules`` after the selection, per
    sample (so pixels Where2comm did not select are not sent)."""
    fusion = model.fusion_net
    config = args["where2comm_fusion"]
    if bool(config.get("multi_scale", False)):
        modules = list(fusion.fuse_modules)
        channels = [int(c) for c in config["num_filters"][: len(modules)]]
    else:
        modules = [fusion.fuse_modules]
        channels = [int(config.get("in_channels", 256))]
    slots = nn.ModuleList(make_slot(c, f"where2comm fuse_modules[{i}] ({c} channels)", sparse_input=True)
                          for i, c in enumerate(channels))
    fusion.revqom_slots = slots
    for fuse, slot in zip(modules, slots):
        fuse.register_forward_pre_hook(CompressBeforeFusion(slot, per_sample=True))
