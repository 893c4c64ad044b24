"""`revqom-infer`: AP@0.3/0.5/0.7 and measured communication of a trained model dir.

    revqom-infer --model_dir DIR [--epoch N|best] [--max_frames N] [--dataset_dir DIR]
    revqom-infer --model_dir DIR --coding entropy --table_frames 20 [--num_stages S]
                 [--tile_loss P --tile_size T --loss_seed N] --tag NAME
    revqom-infer --model_dir DIR --max_bytes 3000 [--fill tiles] [--priority features] --tag NAME
    revqom-infer --model_dir DIR --coding network [--context_network FILE] --tag network
    revqom-infer --model_dir DIR --frame_seed 1 --tag seed1
    revqom-infer --model_dir DIR --save_vis DIR/vis [--vis_frames 10] --save_npy
    revqom-infer --model_dir WHERE2COMM_DIR --comm_thre 0.1 --tag thre0.1

Writes ``DIR/eval.yaml`` and ``DIR/eval_summary.json`` (with ``--tag``:
``eval_<tag>.yaml``, ``eval_summary_<tag>.json``) and prints a one-line table.
Evaluation is repeatable: each frame's point shuffle (OpenCOOD's, which decides the
points a full pillar keeps) is seeded by ``--frame_seed`` and the frame index.
``--save_vis`` and ``--save_npy`` write per-frame pictures and OpenCOOD's arrays
(:mod:`.visualize`); ``--comm_thre`` sets Where2comm's communication threshold
(``where2comm_fusion.communication.threshold``, the knob of its rate) for this evaluation.
The link options send the collaborators' messages through a
:class:`~revqom_plugin.codec.Link` (stage prefix, entropy coding, a byte budget per
collaborator and frame, tile packet loss).
AP is OpenCOOD's matching with detections sorted globally by score (``ap30`` ...);
OpenCOOD's frame-ordered variant is alongside (``ap30_per_frame`` ...). On data whose
yamls carry ``num_lidar_hits_per_agent`` (the synthetic data) AP is also split into
objects the ego sees and objects only collaborators see (``ap30_ego_visible``,
``ap30_collab_only`` ..., ``num_gt_ego_visible``, ``num_gt_collab_only``; see
:mod:`.frames` and :class:`.metrics.SplitDetectionStats`).
"""

from __future__ import annotations

import argparse
import gzip
import json
import math
import re
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from torch.utils.data import DataLoader
from tqdm import tqdm

from ..cli import run_tool
from ..codec import PLAIN_LINK, Link
from ..codec.link import CODINGS, FILLS, PRIORITIES
from ..errors import UsageError, UserError
from .batch import resolve_device, to_device
from .builder import build_model
from .checkpoint import load_strict, resolve_checkpoint
from .config import ReVQomSettings, revqom_settings
from .datasets import build_dataset
from .hypes import load_hypes, save_hypes
from .metrics import (
    BOOTSTRAP_RESAMPLES,
    VISIBILITY_SUBSETS_VERSION,
    DetectionStats,
    FrameMatches,
    SplitDetectionStats,
)
from .meter import CommunicationMeter
from .shims import require_opencood
from .slots import BYPASS_ROWS, codec_slots, measuring_slots
from .stack import evaluation_gt_range
from .stack.evaluation import opencood_eval_results
from .tables import CONTEXT_NETWORK_FILE, attach_context_network, fit_tables_on_split
from .visualize import FrameOutputs
from .frames import frame_detection_regions, frame_visibility_labels


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--model_dir", required=True, help="a dir written by revqom-train (config.yaml + net_epochN.pth)")
    parser.add_argument("--epoch", type=_epoch_choice,
                        help="N: net_epochN.pth; best: the best-validation net_epoch_bestval_atN.pth (default: "
                             "OpenCOOD's latest.pth when present, else the highest net_epochN.pth)")
    parser.add_argument("--dataset_dir", help="evaluate on this split instead of the config's validate_dir")
    parser.add_argument("--max_frames", type=int, help="evaluate only the first N frames")
    parser.add_argument("--num_workers", type=int, default=2)
    parser.add_argument("--device", default="", help="cpu, cuda or cuda:N (default: cuda:0 when available, else cpu)")
    parser.add_argument("--bootstrap", type=int, default=BOOTSTRAP_RESAMPLES,
                        help="resamples of the 95 %% intervals of every AP over test frames (ap50_ci95 ...; "
                             f"default {BOOTSTRAP_RESAMPLES}, 0: none)")
    parser.add_argument("--frame_seed", type=int, default=0,
                        help="seed of each frame's point shuffle, with the frame index (default 0)")
    parser.add_argument("--save_vis", metavar="DIR",
                        help="write BEV detection pictures (and code maps of ReVQom models) of the first "
                             "--vis_frames frames into DIR")
    parser.add_argument("--vis_frames", type=int, default=10, help="frames pictured by --save_vis (default 10)")
    parser.add_argument("--save_npy", action="store_true",
                        help="write every frame's points, predictions, ground truth, scores (and codes) as .npy "
                             "into MODEL_DIR/npy (npy_<tag> with --tag), as OpenCOOD's --save_npy")
    parser.add_argument("--score_threshold", type=float,
                        help="confidence below which post-processing drops a box, in (0, 1) (default: the config's "
                             "postprocess.target_args.score_threshold)")
    parser.add_argument("--comm_thre", type=float,
                        help="Where2comm: communication threshold on the confidence maps, in [0, 1) (default: "
                             "the config's communication.threshold)")
    wire = parser.add_argument_group("link (collaborators' messages; ReVQom models)")
    wire.add_argument("--coding", default="fixed", choices=list(CODINGS),
                      help="version-2 message coding (entropy, context and auto need --table_frames; network a "
                           "context network, see --context_network)")
    wire.add_argument("--num_stages", type=int, help="stage prefix each collaborator sends (default: all)")
    wire.add_argument("--tile_loss", type=float, help="probability of losing each tile packet, in [0, 1)")
    wire.add_argument("--tile_size", type=int, default=8,
                      help="tile edge in feature-map pixels (with --tile_loss or --max_bytes)")
    wire.add_argument("--max_bytes", type=int,
                      help="each collaborator's byte budget per frame (tile packets, headers included); the "
                           "receiver fills unsent tiles with the ego's features")
    wire.add_argument("--fill", choices=FILLS, default="stages",
                      help="with --max_bytes: stage 0 of every tile first ('stages'), whole tiles in turn ('tiles'), or "
                           "the largest whole-map stage prefix in one message, tiles only if stage 0 does not fit "
                           "('map')")
    wire.add_argument("--priority", choices=PRIORITIES, default="codes",
                      help="with --max_bytes: tiles with the most non-background codes first ('codes'), or those "
                           "whose features differ most from the map's typical pixel ('features')")
    wire.add_argument("--bundle_bytes", type=int,
                      help="with --tile_loss or --max_bytes: send the tiles in tile bundles (one header for many "
                           "tiles) of at most this many bytes; a lost bundle loses all its tiles")
    wire.add_argument("--loss_seed", type=int, default=0, help="seed of the loss pattern")
    wire.add_argument("--table_frames", type=int, default=0,
                      help="fit the entropy tables on this many training-split frames first")
    wire.add_argument("--context_network", metavar="FILE",
                      help="a learned context network (revqom-learned-coding writes MODEL_DIR/"
                           f"{CONTEXT_NETWORK_FILE}, the default of --coding network); given, --coding auto "
                           "may use it too")
    wire.add_argument("--tag", default="", help="write eval_<tag>.yaml and eval_summary_<tag>.json")
    wire.add_argument("--bypass_codec", choices=BYPASS_ROWS,
                      help="a diagnostic: the codec passes every map (all) or the collaborators' maps only "
                           "(collaborators; each ego's is coded as trained) unchanged; bytes counted as raw "
                           "float32; not with a link option")
    args = parser.parse_args(argv)
    if args.max_frames is not None and args.max_frames < 1:
        parser.error(f"--max_frames must be >= 1, got {args.max_frames}")
    if args.bootstrap < 0:
        parser.error(f"--bootstrap must be >= 0, got {args.bootstrap}")
    if args.vis_frames < 1:
        parser.error(f"--vis_frames must be >= 1, got {args.vis_frames}")
    if args.score_threshold is not None and not 0.0 < args.score_threshold < 1.0:
        parser.error(f"--score_threshold must be in (0, 1), got {args.score_threshold}")
    if args.comm_thre is not None and not 0.0 <= args.comm_thre < 1.0:
        parser.error(f"--comm_thre must be in [0, 1), got {args.comm_thre}")
    return args


def _epoch_choice(text: str) -> int | str:
    """``--epoch``: an epoch number >= 1 or ``best``."""
    if text == "best":
        return text
    try:
        epoch = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an epoch number or 'best', got {text!r}") from None
    if epoch < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {epoch}")
    return epoch


def link_from_args(args: argparse.Namespace) -> Link:
    """The link the options ask for: the plain link (version-1 messages) unless one of
    ``--coding`` (other than fixed), ``--num_stages``, ``--tile_loss``, ``--max_bytes`` or
    ``--bundle_bytes`` is given (:class:`~revqom_plugin.codec.Link` refuses bundles without tiles)."""
    if args.coding == "fixed" and args.num_stages is None and args.tile_loss is None and args.max_bytes is None \
            and args.bundle_bytes is None:
        return PLAIN_LINK
    return Link(coding=args.coding, num_stages=args.num_stages, tile_loss=args.tile_loss or 0.0,
                tile_size=args.tile_size, seed=args.loss_seed, max_bytes=args.max_bytes, fill=args.fill,
                priority=args.priority, bundle_bytes=args.bundle_bytes)


def method_description(hypes: dict, settings: ReVQomSettings | None) -> dict[str, Any]:
    """Method name, K, n_q and nominal bits per pixel of a hypes dict."""
    fusion = hypes.get("fusion", {}).get("core_method", "")
    core = hypes["model"]["core_method"]
    if settings is not None:
        return {
            "method": f"{core} + ReVQom (K={settings.codebook_size}, n_q={settings.num_stages})",
            "codec": "revqom",
            "K": settings.codebook_size,
            "n_q": settings.num_stages,
            "nominal_bits_per_pixel": settings.num_stages * math.log2(settings.codebook_size),
        }
    compression = hypes["model"]["args"].get("compression")
    if "where2comm" in core:
        codec = "where2comm"
    elif "intermediate" in fusion.lower() and isinstance(compression, int) and compression > 0:
        return {"method": f"{core} + OpenCOOD autoencoder (C/{compression})", "codec": "autoencoder",
                "compression_N": compression, "K": None, "n_q": None}
    elif "intermediate" in fusion.lower():
        codec = "raw"
    else:
        codec = fusion.lower().replace("fusiondataset", "") or "none"
    return {"method": core if codec == "raw" else f"{core} ({codec})", "codec": codec, "K": None, "n_q": None}


class _CommunicationRate:
    """Forward hook keeping the ``com`` rates a (Where2comm) model reports, for the summary."""

    def __init__(self) -> None:
        self.rates: list[float] = []

    def __call__(self, module: torch.nn.Module, inputs: tuple, output: dict) -> None:
        if isinstance(output, dict) and "com" in output:
            self.rates.append(float(output["com"]))


def inference_function(hypes: dict):
    """OpenCOOD's ``inference_utils.inference_{late,early,intermediate}_fusion`` for the hypes' fusion."""
    from opencood.tools import inference_utils

    fusion = hypes["fusion"]["core_method"].lower()
    if "late" in fusion:
        return inference_utils.inference_late_fusion
    if "early" in fusion:
        return inference_utils.inference_early_fusion
    return inference_utils.inference_intermediate_fusion


def _check_request(settings: ReVQomSettings | None, link: Link, table_frames: int, tag: str,
                   bypass_codec: str | None = None) -> None:
    """Refuse evaluation options that do not fit each other or the model."""
    if bypass_codec is not None and bypass_codec not in BYPASS_ROWS:
        raise UsageError(f"bypass_codec must be one of {', '.join(BYPASS_ROWS)}, got {bypass_codec!r}")
    if bypass_codec and settings is None:
        raise UsageError("bypass_codec needs a ReVQom model (compression: revqom): this one has no codec to bypass")
    if bypass_codec and (link != PLAIN_LINK or table_frames):
        raise UsageError("bypass_codec sends no messages: it takes no link options and no entropy tables")
    if tag and not re.fullmatch(r"[A-Za-z0-9_.-]+", tag):
        raise UsageError(f"tag must be letters, digits, '_', '.' or '-', got {tag!r}")
    if table_frames < 0:
        raise UsageError(f"table_frames must be >= 0, got {table_frames}")
    if link.coding not in (None, "fixed", "network") and table_frames == 0:
        raise UsageError(f"coding={link.coding!r} needs entropy tables: pass table_frames > 0 "
                         "(frames of the training split to fit them on)")
    if (link != PLAIN_LINK or table_frames) and settings is None:
        raise UsageError("a link other than the plain one and entropy tables need a ReVQom model "
                         "(compression: revqom)")
    if settings is not None and link.num_stages is not None and link.num_stages > settings.num_stages:
        raise UsageError(f"link.num_stages = {link.num_stages} exceeds the model's n_q = {settings.num_stages}")


def _context_network_path(model_dir: Path, link: Link, context_network: str | None) -> Path | None:
    """The context-network file an evaluation uses: ``context_network`` when given, else
    with the ``network`` coding the model dir's own (:class:`UsageError` if it has none)."""
    if context_network is not None:
        return Path(context_network)
    if link.coding != "network":
        return None
    path = model_dir / CONTEXT_NETWORK_FILE
    if not path.is_file():
        raise UsageError(f"coding='network' needs a context network: {path} does not exist (fit one with "
                         f"revqom-learned-coding {model_dir} --data DATA, or pass context_network)")
    return path


def _where2comm_communication(hypes: dict) -> dict | None:
    """The ``communication`` block of a Where2comm model's hypes, or None for other models."""
    fusion = hypes["model"]["args"].get("where2comm_fusion") or hypes["model"]["args"].get("fusion_args") or {}
    return fusion.get("communication") if isinstance(fusion, dict) else None


def where2comm_threshold(hypes: dict) -> float | None:
    """Where2comm's communication threshold in the hypes (None when the model has none)."""
    communication = _where2comm_communication(hypes)
    return None if communication is None else float(communication.get("threshold", 0) or 0)


def set_where2comm_threshold(hypes: dict, threshold: float) -> None:
    """Set Where2comm's ``communication.threshold`` (``--comm_thre``).

    Raises:
        UsageError: the model is not Where2comm (it has no communication block).
    """
    communication = _where2comm_communication(hypes)
    if communication is None:
        raise UsageError(f"--comm_thre applies to Where2comm models; {hypes['model']['core_method']} has no "
                         "where2comm_fusion.communication block")
    communication["threshold"] = float(threshold)


def set_score_threshold(hypes: dict, threshold: float) -> None:
    """Set the post-processor's confidence threshold (``postprocess.target_args.score_threshold``).

    Raises:
        UsageError: the hypes have no such entry, or ``threshold`` is not in (0, 1).
    """
    target_args = hypes.get("postprocess", {}).get("target_args")
    if not isinstance(target_args, dict) or "score_threshold" not in target_args:
        raise UsageError("--score_threshold: the config has no postprocess.target_args.score_threshold")
    if not 0.0 < threshold < 1.0:
        raise UsageError(f"--score_threshold must be in (0, 1), got {threshold}")
    target_args["score_threshold"] = float(threshold)


class EvaluationError(UserError, ValueError):
    """An evaluation that cannot give a meaningful number (for example no ground truth at all)."""


def _check_ground_truth(stats: FrameStats, hypes: dict, gt_range: list[float]) -> None:
    """Refuse an evaluation without ground truth (its AP would be NaN), naming the likely causes."""
    if stats.detections.num_gt:
        return
    raise EvaluationError(
        f"no ground-truth box in the {stats.detections.num_frames} evaluated frames of {hypes['validate_dir']} "
        f"inside the ground-truth range {gt_range}: AP is undefined. Likely causes: the ego is not the agent "
        "you expect (OpenCOOD takes the first string-sorted agent folder of each scenario as the ego; an RSU "
        "folder with a negative id such as -1 sorts first and is moved last only by OpenCOOD main or this "
        "plug-in's rsu_ego_order shim), or the range does not cover the labels (postprocess.gt_range, else "
        "OpenCOOD's GT_RANGE; and the z limits of cav_lidar_range)")


@dataclass
class FrameStats:
    """Everything an evaluation accumulates over frames."""

    detections: DetectionStats = field(default_factory=DetectionStats)
    split: SplitDetectionStats | None = field(default_factory=SplitDetectionStats)
    meter: CommunicationMeter = field(default_factory=CommunicationMeter)
    seconds: float = 0.0
    where2comm_rate: float | None = None


def run_frames(model: torch.nn.Module, hypes: dict, dataset: Any, max_frames: int | None, num_workers: int,
               device: torch.device, outputs: FrameOutputs | None = None) -> FrameStats:
    """Inference over the first ``max_frames`` frames of ``dataset`` (batch 1): AP, visibility
    split, bytes; ``outputs`` writes the frames' pictures and arrays."""
    loader = DataLoader(dataset, batch_size=1, shuffle=False, num_workers=num_workers,
                        collate_fn=dataset.collate_batch_test)
    infer = inference_function(hypes)
    communication = _CommunicationRate()
    hook = model.register_forward_hook(communication)
    stats = FrameStats()
    slots = measuring_slots(model)
    total = len(loader) if max_frames is None else min(max_frames, len(loader))
    start = time.perf_counter()
    try:
        with torch.no_grad():
            for i, batch in enumerate(tqdm(loader, total=total, desc="inference", leave=False)):
                if i >= total:
                    break
                batch = to_device(batch, device)
                pred_box, pred_score, gt_box = infer(batch, model, dataset)
                stats.detections.add_frame(pred_box, pred_score, gt_box)
                if stats.split is not None:
                    labels = frame_visibility_labels(dataset, i, batch, gt_box)
                    if labels is None:
                        stats.split = None  # the data carries no hit counts (not the synthetic data)
                    else:
                        regions = frame_detection_regions(dataset, i, pred_box)
                        stats.split.add_frame(pred_box, pred_score, gt_box, labels, regions)
                stats.meter.add_frame([record for slot in slots for record in slot.records])
                if outputs is not None:
                    outputs.add(dataset, i, pred_box, pred_score, gt_box, codec_slots(model), hypes.get("name", ""))
    finally:
        hook.remove()
    stats.seconds = time.perf_counter() - start
    if communication.rates:
        stats.where2comm_rate = sum(communication.rates) / len(communication.rates)
    return stats


def model_hypes(model_dir: str | Path, dataset_dir: str | None = None) -> dict:
    """A model dir's ``config.yaml`` (OpenCOOD must import), with ``validate_dir`` set to
    ``dataset_dir`` when one is given."""
    require_opencood()
    hypes = load_hypes(Path(model_dir) / "config.yaml")
    if dataset_dir:
        hypes["validate_dir"] = dataset_dir
    return hypes


def load_trained_model(model_dir: str | Path, dataset_dir: str | None = None,
                       device: torch.device | None = None,
                       comm_thre: float | None = None) -> tuple[dict, ReVQomSettings | None, torch.nn.Module]:
    """``(hypes, ReVQom settings or None, model)`` of a model dir: :func:`model_hypes`, the
    model built from them with its latest checkpoint loaded strictly, on ``device`` (default
    the CPU) in eval mode; ``comm_thre`` sets a Where2comm model's threshold
    (:func:`set_where2comm_threshold`)."""
    hypes = model_hypes(model_dir, dataset_dir)
    if comm_thre is not None:
        set_where2comm_threshold(hypes, comm_thre)
    settings = revqom_settings(hypes)
    model = build_model(hypes, settings)
    load_strict(model, resolve_checkpoint(str(model_dir), None))
    model.to(device or torch.device("cpu")).eval()
    return hypes, settings, model


def evaluate(model_dir: str, epoch: int | str | None = None, dataset_dir: str | None = None,
             max_frames: int | None = None, num_workers: int = 2, device_name: str = "",
             link: Link = PLAIN_LINK, table_frames: int = 0, tag: str = "",
             frame_seed: int = 0, save_vis: str | None = None, vis_frames: int = 10, save_npy: bool = False,
             comm_thre: float | None = None, bootstrap: int = BOOTSTRAP_RESAMPLES,
             score_threshold: float | None = None, bypass_codec: str | None = None,
             context_network: str | None = None) -> dict[str, Any]:
    """Run inference over a split; returns the summary written to ``eval_summary.json``.

    Args:
        epoch: which checkpoint of ``model_dir`` (see :func:`~.checkpoint.resolve_checkpoint`):
            N, ``"best"`` or None (the latest).
        device_name: ``--device`` (see :func:`~.batch.resolve_device`).
        link: what the collaborators' messages go through (ReVQom models only; default
            version-1 fixed-rate messages, nothing lost).
        table_frames: first fit the codecs' entropy tables on this many frames of the
            training split (``root_dir``); required (> 0) for codings other than ``fixed``.
            The context model is fitted too for ``context`` and ``auto``.
        tag: write ``eval_<tag>.yaml`` and ``eval_summary_<tag>.json`` instead.
        frame_seed: with the frame index, seeds each frame's random draws in loading
            (see :class:`~.datasets.FrameSeededDataset`); the same seed gives the same result.
        save_vis, vis_frames, save_npy: per-frame outputs (:class:`~.visualize.FrameOutputs`).
        comm_thre: Where2comm's communication threshold for this evaluation (written to
            the summary as ``comm_thre``).
        score_threshold: the post-processor's confidence threshold for this evaluation
            (default: the config's); the summary records the one used as ``score_threshold``.
        bootstrap: resamples of the APs' 95 % intervals over test frames (0: none); every
            frame's matches go to ``eval_frames[_tag].json.gz`` for paired comparisons.
        bypass_codec: a diagnostic of a ReVQom model (:attr:`~.slots.CodecSlot.bypass`): ``"all"``,
            its codecs pass every map unchanged; ``"collaborators"``, the collaborators' maps
            only (each ego's is coded and decoded as trained). The summary records it as
            ``codec_bypassed`` and counts raw float32 bytes.
        context_network: a context-network file to attach to the codec slots it was fitted
            on (default with ``link.coding == "network"``: ``MODEL_DIR/context_network.safetensors``,
            written by ``revqom-learned-coding``); the summary records its file and digest.
    """
    model_path = Path(model_dir)
    hypes = model_hypes(model_path, dataset_dir)
    settings = revqom_settings(hypes)
    _check_request(settings, link, table_frames, tag, bypass_codec)
    network_path = _context_network_path(model_path, link, context_network)
    if network_path is not None and (settings is None or bypass_codec):
        raise UsageError("a context network codes ReVQom messages: it needs a ReVQom model and no bypass_codec")
    if comm_thre is not None:
        set_where2comm_threshold(hypes, comm_thre)
    if score_threshold is not None:
        set_score_threshold(hypes, score_threshold)
    device = resolve_device(device_name)
    checkpoint = resolve_checkpoint(str(model_path), epoch)
    model = build_model(hypes, settings, probe_raw=True)
    load_strict(model, checkpoint)
    model.to(device).eval()
    slots = codec_slots(model)
    used_table_frames = 0
    if table_frames:
        context = link.coding in {"context", "auto"}
        used_table_frames = fit_tables_on_split(model, hypes, table_frames, context, num_workers, frame_seed)
    network = None if network_path is None else attach_context_network(model, network_path)
    for slot in slots:
        slot.link = link
        slot.bypass = bypass_codec
    with evaluation_gt_range(hypes) as gt_range:  # postprocess.gt_range when set, else OpenCOOD's
        dataset = build_dataset(hypes, visualize=False, train=False, frame_seed=frame_seed)
        npy_dir = model_path / (f"npy_{tag}" if tag else "npy") if save_npy else None
        outputs = FrameOutputs(hypes, None if save_vis is None else Path(save_vis), npy_dir, vis_frames)
        stats = run_frames(model, hypes, dataset, max_frames, num_workers, device, outputs if outputs.active else None)
    _check_ground_truth(stats, hypes, gt_range)
    description = method_description(hypes, settings)
    summary: dict[str, Any] = {**description, **stats.detections.summary(bootstrap), **stats.meter.summary()}
    if stats.split is not None and stats.split.num_frames:
        summary.update(stats.split.summary(bootstrap))
    summary.update(num_frames=stats.detections.num_frames, checkpoint=Path(checkpoint).name,
                   seconds_per_frame=stats.seconds / max(1, stats.detections.num_frames),
                   dataset=hypes["validate_dir"], gt_range=gt_range, frame_seed=frame_seed,
                   score_threshold=hypes["postprocess"]["target_args"].get("score_threshold"),
                   visibility_subsets_version=VISIBILITY_SUBSETS_VERSION)
    if stats.where2comm_rate is not None:
        summary["where2comm_rate"] = stats.where2comm_rate  # the model's own ``com``: selected / (L H W)
        summary["comm_thre"] = where2comm_threshold(hypes)
    if description["codec"] in {"none", "late"}:
        summary.update(bits_per_pixel=0.0, bytes_per_agent_frame=0.0, compression_ratio=None)
    if bypass_codec:
        passed = "codec bypassed" if bypass_codec == "all" else "collaborators' maps raw"
        summary.update(codec_bypassed=bypass_codec, method=f"{description['method']}, {passed}")
    elif settings is not None:
        tables = [slot.wire.entropy_tables for slot in slots]
        summary.update(stats.meter.code_summary(tables, None if link == PLAIN_LINK else link))
    if table_frames:
        summary["table_frames"] = used_table_frames
    if network is not None:
        summary.update(context_network=str(network_path), context_network_digest=network.digest.hex())
    write_results(model_path, summary, stats.detections, tag)
    write_frame_matches(model_path / f"{frame_matches_stem(tag)}.json.gz", stats)
    return summary


def frame_matches_stem(tag: str = "") -> str:
    """The file name, without suffix, of an evaluation's per-frame matches: ``eval_frames[_tag]``."""
    return f"eval_frames_{tag}" if tag else "eval_frames"


def frame_matches_file(folder: Path, tag: str = "") -> Path:
    """The per-frame match record of the evaluation ``tag`` in ``folder``: the gzip-compressed
    ``.json.gz`` that :func:`write_frame_matches` writes, else a plain ``.json`` of earlier releases."""
    stem = frame_matches_stem(tag)
    compressed = Path(folder) / f"{stem}.json.gz"
    return compressed if compressed.is_file() else Path(folder) / f"{stem}.json"


def write_frame_matches(path: Path, stats: FrameStats) -> None:
    """Every frame's matches per IoU (and per visibility subset): ``{"all": {"0.5": [[tp],
    [fp], [score], num_gt] per frame, ...}, "ego_visible": ..., "collab_only": ...}``, read by
    :func:`read_frame_matches` for the paired bootstrap of two evaluations. A ``.gz`` path is
    written gzip-compressed (no time stamp: the same matches give the same bytes)."""
    record: dict[str, Any] = {"all": {str(iou): frames for iou, frames in stats.detections.frames.items()}}
    if stats.split is not None and stats.split.num_frames:
        for subset, per_iou in stats.split.frames.items():
            record[subset] = {str(iou): frames for iou, frames in per_iou.items()}
    text = json.dumps(record, separators=(",", ":")).encode()
    Path(path).write_bytes(gzip.compress(text, mtime=0) if Path(path).suffix == ".gz" else text)


def read_frame_matches(path: Path) -> dict[str, dict[float, list[FrameMatches]]]:
    """What :func:`write_frame_matches` wrote (``.json`` or ``.json.gz``): subset -> IoU ->
    per-frame matches.

    Raises:
        UsageError: the file is missing or not such a record.
    """
    try:
        raw = Path(path).read_bytes()
        record = json.loads(gzip.decompress(raw) if Path(path).suffix == ".gz" else raw)
        return {subset: {float(iou): [(list(f[0]), list(f[1]), list(f[2]), int(f[3])) for f in frames]
                         for iou, frames in per_iou.items()} for subset, per_iou in record.items()}
    except (OSError, EOFError, ValueError, TypeError, IndexError, AttributeError) as error:
        raise UsageError(f"{path}: not a per-frame match record of revqom-infer ({error})") from error


def without_nan(value: Any) -> Any:
    """``value`` with every NaN float replaced by None (JSON and YAML ``null``): undefined, not a number."""
    if isinstance(value, dict):
        return {k: without_nan(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [without_nan(v) for v in value]
    if isinstance(value, float) and math.isnan(value):
        return None
    return value


def write_results(model_path: Path, summary: dict[str, Any], detections: DetectionStats, tag: str = "") -> None:
    """``eval[_tag].yaml`` in OpenCOOD's format and ``eval_summary[_tag].json`` with ours.

    ``eval.yaml`` starts with OpenCOOD's own keys and numbers (``ap30``, ``ap_50``,
    ``ap_70``, ``mpre_*``, ``mrec_*``: per-frame order, as OpenCOOD reports by default;
    plus ``ap_30``), so OpenCOOD's result scripts read it; our keys follow, the global-sort
    APs as ``ap30_global_sort`` ... The JSON summary keeps our names (``ap30`` is the
    global sort there). Undefined numbers are written as null.
    """
    opencood_keys = {"ap30", "ap50", "ap70", "ap30_per_frame", "ap50_per_frame", "ap70_per_frame"}
    ours = {f"{key}_global_sort": summary[key] for key in ("ap30", "ap50", "ap70")}
    ours.update({k: v for k, v in summary.items() if k not in opencood_keys})
    suffix = f"_{tag}" if tag else ""
    save_hypes(without_nan({**opencood_eval_results(detections.result_stat), **ours}),
               model_path / f"eval{suffix}.yaml")
    (model_path / f"eval_summary{suffix}.json").write_text(json.dumps(without_nan(summary), indent=2,
                                                                      allow_nan=False))


def format_row(summary: dict[str, Any]) -> str:
    ratio = summary.get("compression_ratio")
    ratio_text = "-" if ratio is None else f"{ratio:.0f}x"
    return (
        f"| {summary['method']} | {summary['bits_per_pixel']:.2f} | {summary['bytes_per_agent_frame']:.0f} | "
        f"{summary['ap30']:.3f} | {summary['ap50']:.3f} | {summary['ap70']:.3f} | {ratio_text} | "
        f"{summary['num_frames']} |"
    )


TABLE_HEADER = (
    "| method | bpp | bytes/agent/frame | AP@0.3 | AP@0.5 | AP@0.7 | compression | frames |\n"
    "|---|---|---|---|---|---|---|---|"
)


def main(argv: list[str] | None = None) -> int:
    """``revqom-infer`` (see the module docstring); user errors end in one line (exit 2)."""
    return run_tool("revqom-infer", infer_main, argv)


def infer_main(argv: list[str]) -> int:
    args = parse_args(argv)
    summary = evaluate(args.model_dir, args.epoch, args.dataset_dir, args.max_frames, args.num_workers, args.device,
                       link=link_from_args(args), table_frames=args.table_frames, tag=args.tag,
                       frame_seed=args.frame_seed, save_vis=args.save_vis, vis_frames=args.vis_frames,
                       save_npy=args.save_npy, comm_thre=args.comm_thre, bootstrap=args.bootstrap,
                       score_threshold=args.score_threshold, bypass_codec=args.bypass_codec,
                       context_network=args.context_network)
    print(TABLE_HEADER)
    print(format_row(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
