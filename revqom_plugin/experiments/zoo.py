"""`revqom-zoo`: the model zoo of the synthetic benchmark: train, evaluate and publish.

    revqom-zoo [--data data/synthetic_zoo] [--runs runs/zoo] [--zoo zoo] [--only NAME,NAME]
               [--steps train,evaluate,learned,publish,report] [--tags plain,entropy] [--device cpu|cuda:N]
               [--num_workers 1]

Every model of :data:`ZOO` is trained with ``revqom-train`` on the ``zoo`` data preset
(``revqom-make-data --preset zoo``: 2000 / 150 / 300 frames of 3 agents), the ones with
``init_from`` from the zoo's raw CoBEVT, in the order listed; a run whose last
checkpoint exists is not trained again and an evaluation whose summary exists is not
run again, so an interrupted ``make zoo`` resumes. Each model is evaluated on the test
split (with 95 % intervals over test frames); Where2comm at several communication
thresholds. ``learned`` fits a learned context model on each of :data:`LEARNED_CODING_MODELS`
(``revqom-learned-coding``) and then evaluates it in real network-coded messages under the
byte budgets (:data:`MAP_FILL_NETWORK`). ``publish`` copies into ``ZOO/<name>/``: ``config.yaml`` (data paths
relative to the repository: ``data/synthetic_zoo/...``), the final ``net_epochN.pth``,
the evaluations (``eval_summary*.json``, ``eval_frames*.json.gz``: every frame's matches,
for paired comparisons), ``learned`` 's learned context model and its measurement
(:data:`LEARNED_CODING_FILES`, on :data:`LEARNED_CODING_MODELS`), the tensorboard log, the data protocol and ``recipe.yaml``
(the command, seed, steps, wall time and machine), and writes ``ZOO/README.md``.
``report`` writes the tables, the claims and the rate-accuracy plot of the published zoo
into ``--report_dir`` (:mod:`.zoo_report`).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import sys
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from ..cli import run_tool
from ..codec import PLAIN_LINK, Link
from ..errors import UsageError
from ..formats.yaml_files import load_yaml_file, save_yaml_file
from ..opencood.hypes import load_hypes, save_hypes
from .compare import format_value
from .runs import prepare_hypes, train_model

DEFAULT_DATA = "data/synthetic_zoo"
STEPS = ("train", "evaluate", "learned", "publish", "report")
#: fine-tuning steps (batches of 2 frames) and learning rate of every model initialised from the raw
#: CoBEVT; fine-tuning runs skip the validation pass (one epoch: no best checkpoint to pick)
FINE_TUNE_STEPS = 100
FINE_TUNE_LR = 0.001
#: the fine-tunes' learning rate decays from FINE_TUNE_LR to this along a cosine over their steps
FINE_TUNE_LR_MIN = 1e-5
#: the fine-tunes' schedule: OpenCOOD main's per-iteration ``cosineannealwarm`` (no warm-up) over
#: the steps that run (revqom-train spans ``--max_batches`` steps, not the loader's length).
#: Release 3's fine-tunes kept lr 0.001 to their last step
FINE_TUNE_SCHEDULE = {"core_method": "cosineannealwarm", "epoches": 1, "warmup_lr": FINE_TUNE_LR_MIN,
                      "warmup_epoches": 0, "lr_min": FINE_TUNE_LR_MIN}
#: decaying steps that turn the one-epoch raw CoBEVT into FINE_TUNE_BASE
BASE_DECAY_STEPS = 300


#: the post-processor's confidence threshold of every zoo (and demo) evaluation. The hypes'
#: 0.2 (OpenCOOD's PointPillars value) made AP measure calibration on these short trainings:
#: ReVQom-S seed 0's highest score on 40 test frames was 0.204, so it kept 0.08 boxes a frame
#: (AP@0.5 0.004) while seed 1, equally good in validation loss, kept 9.5 (0.207). Below 0.2
#: the AP ranks the boxes of every model instead of cutting off the least confident ones.
EVALUATION_SCORE_THRESHOLD = 0.05


#: a budget evaluation's default link (its tag has no suffix): whole 8x8 tiles, those whose
#: features differ most from the map's typical pixel first, fixed-rate packets
DEFAULT_BUDGET_LINK = {"fill": "tiles", "priority": "features", "tile_size": 8, "coding": "fixed"}


@dataclass(frozen=True)
class ZooEvaluation:
    """One evaluation of a zoo model on the test split: ``tag`` names its files
    (``eval_summary_<tag>.json``); ``comm_thre`` sets Where2comm's threshold, ``coding``
    the message coding (entropy-coded ones fit their tables on training frames),
    ``score_threshold`` the post-processor's confidence threshold; ``bypass_codec`` lets raw
    features through the codec (``"all"`` maps or the ``"collaborators"``' only; a diagnostic,
    see ``inference.evaluate``); ``num_stages`` (a whole-map stage prefix) and ``max_bytes``,
    ``fill``, ``priority``, ``tile_size``, ``bundle_bytes`` (each collaborator's byte budget per
    frame, how it is spent, which tiles first, their edge in map pixels and the size of the tile
    bundles they travel in) set the
    :class:`~revqom_plugin.codec.Link` the collaborators' messages go through."""

    tag: str = ""
    comm_thre: float | None = None
    score_threshold: float = EVALUATION_SCORE_THRESHOLD
    coding: str = "fixed"
    table_frames: int = 0
    bypass_codec: str | None = None
    num_stages: int | None = None
    max_bytes: int | None = None
    fill: str = DEFAULT_BUDGET_LINK["fill"]
    priority: str = DEFAULT_BUDGET_LINK["priority"]
    tile_size: int = DEFAULT_BUDGET_LINK["tile_size"]
    bundle_bytes: int | None = None

    def link(self) -> Link:
        """The link of this evaluation: the plain one (version-1 messages) unless it asks for
        another coding, a stage prefix or a budget."""
        if self.coding == "fixed" and self.num_stages is None and self.max_bytes is None:
            return PLAIN_LINK
        budget = {} if self.max_bytes is None else dict(max_bytes=self.max_bytes, fill=self.fill, priority=self.priority,
                                                        tile_size=self.tile_size, bundle_bytes=self.bundle_bytes)
        return Link(coding=self.coding, num_stages=self.num_stages, **budget)


@dataclass(frozen=True)
class ZooModel:
    """One model of the zoo.

    Attributes:
        name: its folder (``runs/zoo/<name>``, ``zoo/<name>``).
        stem: its hypes file, ``hypes_yaml/synthetic/<stem>.yaml``.
        label: how tables name it.
        init_from: the zoo model it is fine-tuned from (None: trained from scratch).
        epochs: epochs (None: the hypes file's).
        steps: at most this many steps per epoch (None: whole epochs).
        seed: ``revqom-train --seed``.
        lr: the optimizer's learning rate (None: the hypes file's).
        schedule: the ``lr_scheduler`` block (None: the hypes file's).
        model_args: values set in ``model.args`` (``compression: 4`` ...); a dict value
            (``revqom: {keep_ego_features: true}``) updates the block it names.
        evaluations: what is measured on the test split.
    """

    name: str
    stem: str
    label: str
    init_from: str | None = None
    epochs: int | None = None
    steps: int | None = None
    seed: int = 0
    lr: float | None = None
    schedule: dict[str, Any] | None = None
    model_args: dict[str, Any] = field(default_factory=dict)
    evaluations: tuple[ZooEvaluation, ...] = (ZooEvaluation(),)


WHERE2COMM_THRESHOLDS = (0.001, 0.01, 0.03, 0.05, 0.1, 0.3, 0.6)
#: WHERE2COMM_LONG's thresholds: WHERE2COMM_THRESHOLDS and three more where the trained-as-CoBEVT
#: model's rate falls from 4e4 to 0 bytes (its base on 10 test frames: 0.1 -> 39 654, 0.2 -> 742, 0.3 -> 0)
WHERE2COMM_CURVE_THRESHOLDS = tuple(sorted((*WHERE2COMM_THRESHOLDS, 0.15, 0.2, 0.25)))


def where2comm_evaluations(thresholds: tuple[float, ...]) -> tuple[ZooEvaluation, ...]:
    """One evaluation per communication threshold, tagged ``thre<t>``."""
    return tuple(ZooEvaluation(f"thre{t:g}", comm_thre=t) for t in thresholds)


#: fine-tuning steps of the baselines whose new layers change the features' scale, 4x the
#: others': Where2comm's parameter-free fusion hands CoBEVT's heads (trained on the LayerNorm-ed
#: output of CoBEVT's fusion, std 0.75) the raw shrink features (std 27, up to 1875), and the
#: autoencoder's random decoder feeds CoBEVT's fusion; from the one-epoch raw CoBEVT (release 3)
#: their first losses were 2000-5000 and 740 against 1.3 for ReVQom-S, and after 100 steps both
#: detected nothing. LONG_REVQOM and LONG_CONTROL get as many, so that they compare at equal length
BASELINE_ADAPTATION_STEPS = 400
#: training frames the entropy tables of an entropy-coded evaluation are fitted on
ENTROPY_TABLE_FRAMES = 40
ENTROPY = ZooEvaluation("entropy", coding="entropy", table_frames=ENTROPY_TABLE_FRAMES)
#: the context model (each code's row chosen by the previous stage's code at its pixel and the
#: code above it, docs/bitstream.md; release 21): what the order-0 coding leaves on the table
CONTEXT = ZooEvaluation("context", coding="context", table_frames=ENTROPY_TABLE_FRAMES)
#: the fine-tuned model with its codec bypassed (every map raw), and with the collaborators' maps
#: raw (each ego's coded as trained: a lossless link): is what it loses on the collaboration-only
#: cars in the messages, or in what fine-tuning through the codec made of the rest of the model?
BYPASS = ZooEvaluation("bypass", bypass_codec="all")
RAW_MESSAGES = ZooEvaluation("raw_messages", bypass_codec="collaborators")
#: each collaborator's byte budget per frame (release 18; its whole map is 9 254 bytes at 18 bpp):
#: the 8x8 tiles whose features differ most from the map's typical pixel, each with all its stages
#: while they fit (one tile: 190 bytes with its 46-byte header), the others filled in with the
#: ego's features; ``budget<bytes>``
BUDGETS = (4096, 2048, 1024)
BUDGET_TAG = "budget"


def budget_evaluation(max_bytes: int, fill: str = DEFAULT_BUDGET_LINK["fill"],
                      priority: str = DEFAULT_BUDGET_LINK["priority"],
                      tile_size: int = DEFAULT_BUDGET_LINK["tile_size"], coding: str = "fixed",
                      bundle_bytes: int | None = None) -> ZooEvaluation:
    """A byte-budget evaluation, tagged ``budget<bytes>`` (``_<fill>`` / ``_<priority>`` /
    ``_tile<edge>`` where they are not :data:`DEFAULT_BUDGET_LINK`'s, ``_<coding>`` where the tile
    packets are entropy-coded, their tables fitted on ENTROPY_TABLE_FRAMES training frames,
    ``_bundle<bytes>`` where the tiles travel in tile bundles of at most that size)."""
    tag = f"{BUDGET_TAG}{max_bytes}" + ("" if fill == DEFAULT_BUDGET_LINK["fill"] else f"_{fill}") + \
        ("" if priority == DEFAULT_BUDGET_LINK["priority"] else f"_{priority}") + \
        ("" if tile_size == DEFAULT_BUDGET_LINK["tile_size"] else f"_tile{tile_size}") + \
        ("" if coding == "fixed" else f"_{coding}") + ("" if bundle_bytes is None else f"_bundle{bundle_bytes}")
    return ZooEvaluation(tag, max_bytes=max_bytes, fill=fill, priority=priority, tile_size=tile_size, coding=coding,
                         table_frames=0 if coding in ("fixed", "network") else ENTROPY_TABLE_FRAMES,
                         bundle_bytes=bundle_bytes)


#: the budgets on the 400-step best codec (BEST_TRY, against WHERE2COMM_LONG's curve at equal
#: training) and on every seed of the best two-stage model
BUDGET_EVALUATIONS = tuple(budget_evaluation(b) for b in BUDGETS)
#: the other fill (stage 0 of every tile first) at every budget, on every seed of the best
#: two-stage model: does it beat whole tiles over seeds?
STAGES_FILL = tuple(budget_evaluation(b, fill="stages") for b in BUDGETS)
#: the stages fill with context-coded tile packets (release 21), on seed 0 of the best two-stage
#: model: how many more pixels the budget carries when the codes are coded losslessly
CONTEXT_STAGES_FILL = tuple(budget_evaluation(b, fill="stages", coding="context") for b in BUDGETS)
#: the fields of a budget evaluation's link that tell one budget curve from another
BUDGET_LINK_FIELDS = ("fill", "priority", "tile_size", "coding", "bundle_bytes")
#: the largest tile bundle the zoo sends (a datagram within a 1500-byte Ethernet MTU)
BUNDLE_BYTES = 1400
#: the context-coded stages fill in tile bundles (release 21: a 37-byte header per bundle and 7
#: bytes per tile, against 46 per tile packet), on every seed of the best two-stage model and on
#: BEST_TRY (against WHERE2COMM_LONG at equal training)
BUNDLED_CONTEXT_STAGES_FILL = tuple(budget_evaluation(b, fill="stages", coding="context", bundle_bytes=BUNDLE_BYTES)
                                    for b in BUDGETS)
#: the link of the budget curves the rate-accuracy plot draws (release 21; release 18-20's
#: drew DEFAULT_BUDGET_LINK): BUNDLED_CONTEXT_STAGES_FILL's, the zoo's best use of a budget with tables
PLOTTED_BUDGET_LINK = {key: getattr(BUNDLED_CONTEXT_STAGES_FILL[0], key) for key in BUDGET_LINK_FIELDS}
#: whole-map stage prefixes (stage 0, stages 0-1), context-coded, in one message per collaborator
#: (one 54-byte header, every pixel): against the budgets of about as many bytes; ``stages<n>_context``;
#: on every seed of the best two-stage model and on BEST_TRY
CONTEXT_PREFIXES = tuple(ZooEvaluation(f"stages{n}_context", coding="context", num_stages=n,
                                       table_frames=ENTROPY_TABLE_FRAMES) for n in (1, 2))
#: nothing sent (a budget of 1 byte: every collaborator pixel the ego's), the model's floor; on
#: seed 0 of the best two-stage model
NOTHING_SENT = budget_evaluation(1)
#: 16x16 tiles at 4 and 2 kB, whole tiles (a 622-byte packet, 46 bytes of it header and CRC,
#: against 190 and 46 for 8x8): is a coarser choice of tiles worth the header it saves? On seed 0
LARGE_TILES = tuple(budget_evaluation(b, tile_size=16) for b in BUDGETS[:2])


def best_second_stage_evaluations(seed: int) -> tuple[ZooEvaluation, ...]:
    """The best two-stage model's evaluations beyond its first stage's, for ``seed``:
    :data:`BUDGET_EVALUATIONS`, :data:`STAGES_FILL`, :data:`BUNDLED_CONTEXT_STAGES_FILL`,
    :data:`CONTEXT_PREFIXES` and :data:`CONTEXT` (the context-coded rate of the zoo's
    best-converged codec) on every seed; on seed 0 :data:`NOTHING_SENT` (release 18's),
    :data:`LARGE_TILES`, :data:`ENTROPY` and :data:`CONTEXT_STAGES_FILL`."""
    return (*BUDGET_EVALUATIONS, *STAGES_FILL, *BUNDLED_CONTEXT_STAGES_FILL, *CONTEXT_PREFIXES, CONTEXT,
            *((NOTHING_SENT, *LARGE_TILES, ENTROPY, *CONTEXT_STAGES_FILL) if seed == 0 else ()))


#: epochs of the raw CoBEVT in the zoo: one pass over the 2000 training frames (about 50 min
#: on 2 CPU cores; the hypes file's 3 epochs are for users with a GPU)
RAW_EPOCHS = 1


#: raw CoBEVT one epoch, then BASE_DECAY_STEPS decaying steps: what every decaying fine-tune starts from
FINE_TUNE_BASE = "cobevt_raw_decayed"
#: raw CoBEVT fine-tuned exactly as the other models (steps, schedule, seed 0): what they are
#: compared with, so that a difference measures the method and not the extra steps
CONTROL = "cobevt_raw_finetuned"
#: the fine-tuning seeds of ReVQom-S, its control and its own-ego variant
SEEDS = (0, 1, 2)


def fine_tune(name: str, stem: str, label: str, seed: int = 0, steps: int = FINE_TUNE_STEPS,
              base: str = FINE_TUNE_BASE, lr: float = FINE_TUNE_LR, **changes: Any) -> ZooModel:
    """A model fine-tuned from ``base``: ``steps`` steps, lr decaying from ``lr`` to FINE_TUNE_LR_MIN."""
    return ZooModel(name, stem, label, init_from=base, epochs=1, steps=steps, seed=seed,
                    lr=lr, schedule=FINE_TUNE_SCHEDULE, **changes)


def seeded_name(name: str, seed: int) -> str:
    """A zoo model's name for fine-tuning seed ``seed``: ``name`` for seed 0, else ``name_seed<i>``."""
    return name if seed == 0 else f"{name}_seed{seed}"


def control_name(seed: int) -> str:
    """The control of fine-tuning seed ``seed`` (seed 0's is CONTROL)."""
    return seeded_name(CONTROL, seed)


def revqom_name(seed: int) -> str:
    return f"cobevt_revqom_k64_seed{seed}"


def own_ego_name(seed: int) -> str:
    return f"cobevt_revqom_k64_own_ego_seed{seed}"


def control_entry(seed: int) -> ZooModel:
    return fine_tune(control_name(seed), "point_pillar_cobevt",
                     f"CoBEVT, raw features, the same fine-tuning (control), seed {seed}", seed)


def revqom_entry(seed: int, steps: int = FINE_TUNE_STEPS) -> ZooModel:
    """ReVQom-S fine-tuned ``steps`` steps with ``seed`` (seed 0 is also measured entropy-coded);
    the models of BASELINE_ADAPTATION_STEPS steps are named by :func:`long_revqom_name`."""
    if steps == FINE_TUNE_STEPS:
        name, label = revqom_name(seed), f"CoBEVT + ReVQom-S (K=64, n_q=3), fine-tuning seed {seed}"
    else:
        name, label = long_revqom_name(seed), f"CoBEVT + ReVQom-S, {steps} fine-tuning steps, seed {seed}"
    return fine_tune(name, "point_pillar_cobevt_revqom_k64", label, seed, steps=steps,
                     evaluations=(ZooEvaluation(), ENTROPY) if seed == 0 else (ZooEvaluation(),))


#: ReVQom-S fine-tuned as long as the baselines (BASELINE_ADAPTATION_STEPS; seed 0's name,
#: seeds 1-2 add ``_seed<i>``) and its control (seed 0)
LONG_REVQOM = "cobevt_revqom_k64_long"
LONG_CONTROL = "cobevt_raw_finetuned_long"
#: the own-ego variant fine-tuned as long (seed 0)
LONG_OWN_EGO = "cobevt_revqom_k64_long_own_ego"
#: no collaboration fine-tuned as long (seed 0)
LONG_NO_COLLABORATION = "no_collaboration_long"
#: ReVQom-S and raw CoBEVT (its control) fine-tuned LONGER_STEPS steps (seed 0): does the gap
#: between them keep shrinking with the fine-tuning length?
LONGER_STEPS = 2 * BASELINE_ADAPTATION_STEPS
LONGER_REVQOM = f"cobevt_revqom_k64_{LONGER_STEPS}steps"
LONGER_CONTROL = f"cobevt_raw_finetuned_{LONGER_STEPS}steps"


def long_revqom_name(seed: int) -> str:
    return seeded_name(LONG_REVQOM, seed)


#: the fine-tuning seeds of LONG_CONTROL (``_seed<i>`` for seeds other than 0); a 400-step
#: model of another seed is held against seed 0's
LONG_CONTROL_SEEDS = SEEDS


def long_control_name(seed: int) -> str:
    """LONG_CONTROL fine-tuned with ``seed`` (``_seed<i>`` for seeds other than 0)."""
    return seeded_name(LONG_CONTROL, seed)


def long_control_entry(seed: int) -> ZooModel:
    return fine_tune(long_control_name(seed), "point_pillar_cobevt",
                     f"CoBEVT, raw features, {BASELINE_ADAPTATION_STEPS} fine-tuning steps (control), seed {seed}",
                     seed, steps=BASELINE_ADAPTATION_STEPS)


def own_ego_entry(seed: int, name: str | None = None, steps: int = FINE_TUNE_STEPS) -> ZooModel:
    """ReVQom-S whose ego fuses its own raw features: only what crosses the link is quantized."""
    length = "" if steps == FINE_TUNE_STEPS else f", {steps} fine-tuning steps"
    return fine_tune(name or own_ego_name(seed), "point_pillar_cobevt_revqom_k64",
                     f"CoBEVT + ReVQom-S, the ego keeps its own features{length}, seed {seed}", seed,
                     steps=steps, model_args={"revqom": {"keep_ego_features": True}})


def setting_entry(name: str, stem: str, setting: str, model_args: dict[str, Any] | None = None,
                  evaluations: tuple[ZooEvaluation, ...] = (ZooEvaluation(),), seed: int = 0) -> ZooModel:
    """ReVQom with one setting changed from ReVQom-S (seed 0, BASELINE_ADAPTATION_STEPS steps):
    the K sweep and the ablations, each paired with LONG_REVQOM and LONG_CONTROL."""
    label = f"CoBEVT + ReVQom, {setting}, {BASELINE_ADAPTATION_STEPS} fine-tuning steps" + (f", seed {seed}" if seed else "")
    return fine_tune(name, stem, label, seed, steps=BASELINE_ADAPTATION_STEPS, model_args=model_args or {},
                     evaluations=evaluations)


#: the K sweep and the ablations at BASELINE_ADAPTATION_STEPS, one seed each, in the order the
#: claims need them: their role in the claims (a field of :class:`~.zoo_report.Recipe`) ->
#: (zoo name, hypes stem, the setting in words, model_args)
SETTINGS: dict[str, tuple[str, str, str, dict[str, Any]]] = {
    "k4": ("cobevt_revqom_k4_long", "point_pillar_cobevt_revqom_k4", "K=4 (6 bpp)", {}),
    "alpha_099": ("cobevt_revqom_k64_long_alpha099", "point_pillar_cobevt_revqom_k64", "EMA alpha 0.99",
                  {"revqom": {"ema_alpha": 0.99}}),
    # claim (d)'s other reading: the paper's "standard VQ (EMA = 0.99)" is VQ-VAE's decay 0.99
    "alpha_001": ("cobevt_revqom_k64_long_alpha001", "point_pillar_cobevt_revqom_k64",
                  "EMA alpha 0.01 (decay 0.99)", {"revqom": {"ema_alpha": 0.01}}),
    "k256": ("cobevt_revqom_k256_long", "point_pillar_cobevt_revqom_k256", "K=256 (24 bpp)", {}),
    "k1024": ("cobevt_revqom_k1024_long", "point_pillar_cobevt_revqom_k1024", "K=1024 (30 bpp)", {}),
    "nq4": ("cobevt_revqom_k64_long_nq4", "point_pillar_cobevt_revqom_k64", "n_q=4 (24 bpp)",
            {"revqom": {"num_stages": 4}}),
    "nq2": ("cobevt_revqom_k64_long_nq2", "point_pillar_cobevt_revqom_k64", "n_q=2 (12 bpp)",
            {"revqom": {"num_stages": 2}}),
    "crr4": ("cobevt_revqom_k64_long_crr4", "point_pillar_cobevt_revqom_k64", "C_rr=4 (C_r=32)",
             {"revqom": {"channel_reduction_ratio": 4}}),
    "crr16": ("cobevt_revqom_k64_long_crr16", "point_pillar_cobevt_revqom_k64", "C_rr=16 (C_r=8)",
              {"revqom": {"channel_reduction_ratio": 16}}),
    "k16": ("cobevt_revqom_k16_long", "point_pillar_cobevt_revqom_k16", "K=16 (12 bpp)", {}),
}
#: role -> zoo name of the SETTINGS models
LONG_SETTINGS = {role: name for role, (name, *_) in SETTINGS.items()}
#: the SETTINGS of claims (d)-(f) whose one-seed verdicts rest on a few points (K = 256 and 1024,
#: alpha 0.99, n_q = 2 and 4, C_rr = 4), trained with SETTING_SEEDS[1:] too (``_seed<i>``), each seed
#: held against ReVQom-S of its own seed: do those verdicts hold over seeds?
SEEDED_SETTINGS = ("k256", "k1024", "alpha_099", "nq2", "nq4", "crr4")
SETTING_SEEDS = SEEDS[:2]


def seeded_settings() -> dict[str, list[str]]:
    """Role -> zoo names of that SEEDED_SETTINGS model by fine-tuning seed (SETTING_SEEDS)."""
    return {role: [seeded_name(LONG_SETTINGS[role], seed) for seed in SETTING_SEEDS] for role in SEEDED_SETTINGS}


#: changes to ReVQom-S that are not in the paper, tried to close its gap to raw features
#: (BASELINE_ADAPTATION_STEPS, seed 0 each; the report compares each with LONG_REVQOM):
#: zoo name -> (hypes stem, the change in words, model_args)
GAP_TRIES: dict[str, tuple[str, str, dict[str, Any]]] = {
    "cobevt_revqom_k64_long_norecon": ("point_pillar_cobevt_revqom_k64", "no reconstruction loss (recon_weight 0)",
                                       {"revqom": {"recon_weight": 0.0}}),
    "cobevt_revqom_k64_long_decoder3x3": ("point_pillar_cobevt_revqom_k64",
                                          "3x3 post-affine conv in the decoder (spatial context)",
                                          {"revqom": {"decoder_kernel_size": 3}}),
    "cobevt_revqom_k64_long_batchnorm": ("point_pillar_cobevt_revqom_k64",
                                         "BatchNorm instead of GroupNorm (no per-map statistics)",
                                         {"revqom": {"normalization": "batch"}}),
    "cobevt_revqom_k64_long_warmup50": ("point_pillar_cobevt_revqom_k64",
                                        "codec warm-up: the first 50 steps train the codec alone",
                                        {"revqom": {"codec_warmup_steps": 50}}),
    "cobevt_revqom_k64_long_batchnorm_decoder3x3": ("point_pillar_cobevt_revqom_k64",
                                                    "BatchNorm and a 3x3 post-affine conv (the two best tries together)",
                                                    {"revqom": {"normalization": "batch", "decoder_kernel_size": 3}}),
}
#: the best of GAP_TRIES (release 8), trained with SEEDS[1:] too (``_seed<i>``) and LONGER_STEPS
#: long (every seed): does its gain hold over fine-tuning seeds and with the fine-tuning length?
BEST_TRY = "cobevt_revqom_k64_long_batchnorm_decoder3x3"
LONGER_BEST_TRY = f"cobevt_revqom_k64_{LONGER_STEPS}steps_batchnorm_decoder3x3"
#: the fine-tuning seeds of LONGER_BEST_TRY
LONGER_BEST_TRY_SEEDS = SEEDS


def best_try_name(seed: int, steps: int = BASELINE_ADAPTATION_STEPS) -> str:
    """BEST_TRY's name (LONGER_BEST_TRY's for LONGER_STEPS), with ``_seed<i>`` for seeds other than 0."""
    stem = LONGER_BEST_TRY if steps == LONGER_STEPS else BEST_TRY
    return seeded_name(stem, seed)


def best_try_evaluations(steps: int, seed: int) -> tuple[ZooEvaluation, ...]:
    """BEST_TRY's evaluations: plain; at LONGER_STEPS also bypassed both ways, and seed 0 entropy-coded."""
    if steps != LONGER_STEPS:
        return (ZooEvaluation(),)
    return (ZooEvaluation(), ENTROPY, BYPASS, RAW_MESSAGES) if seed == 0 else (ZooEvaluation(), BYPASS, RAW_MESSAGES)


def best_try_entry(seed: int, steps: int = BASELINE_ADAPTATION_STEPS) -> ZooModel:
    """BEST_TRY fine-tuned ``steps`` steps with ``seed`` (named by :func:`best_try_name`; seed 0 of
    LONGER_STEPS is also measured entropy-coded)."""
    stem, change, args = GAP_TRIES[BEST_TRY]
    return fine_tune(best_try_name(seed, steps), stem, f"CoBEVT + ReVQom, {change}, {steps} fine-tuning steps, seed {seed}", seed,
                     steps=steps, model_args=args,
                     evaluations=best_try_evaluations(steps, seed))


#: the best try at smaller codebooks (400 steps, seed 0): does fixing the scale help where K is
#: small? Recipe role -> (zoo name, hypes stem, K in words)
BEST_TRY_K_SWEEP: dict[str, tuple[str, str, str]] = {
    "k4": ("cobevt_revqom_k4_long_batchnorm_decoder3x3", "point_pillar_cobevt_revqom_k4", "K=4 (6 bpp)"),
}


#: OpenCOOD's ``compression: N`` autoencoder fine-tuned from FINE_TUNE_BASE exactly as
#: LONG_REVQOM (BASELINE_ADAPTATION_STEPS decaying steps, seed 0): the same start as the codec
#: it is compared with, unlike release 3's ``cobevt_autoencoder_c<N>``. N -> zoo name
AUTOENCODER_FROM_BASE = {n: f"cobevt_autoencoder_c{n}_long" for n in (4, 16, 32)}
#: the N of AUTOENCODER_FROM_BASE fine-tuned with AUTOENCODER_SEEDS too (``_seed<i>``): C/16
#: reached AP@0.5 0.58 where C/4 and C/32 stayed below 0.1, so is the seed or N what decides?
AUTOENCODER_SEEDED = (4, 16)
AUTOENCODER_SEEDS = SEEDS[:2]


#: V2X-ViT made as CoBEVT is: RAW_EPOCHS from scratch (V2XVIT_RAW), BASE_DECAY_STEPS decaying
#: steps (V2XVIT_BASE), then ReVQom-S (V2XVIT_REVQOM) and its control (V2XVIT_CONTROL) each
#: fine-tuned BASELINE_ADAPTATION_STEPS from that base (seed 0). Its fusion cannot start from
#: CoBEVT's: CoBEVT's heads read the LayerNorm-ed output of CoBEVT's fusion, and fed the raw
#: shrink features through a V2X-ViT fusion whose residual branches start at zero, the first loss
#: was 2200, as high as with V2X-ViT's random initialisation
V2XVIT_RAW = "v2xvit_raw"
V2XVIT_BASE = "v2xvit_raw_decayed"
V2XVIT_CONTROL = "v2xvit_raw_finetuned_long"
V2XVIT_REVQOM = "v2xvit_revqom_k64_long"
#: the best codec (BEST_TRY's change of ReVQom-S) on V2X-ViT, fine-tuned as V2XVIT_REVQOM
V2XVIT_BEST_TRY = "v2xvit_revqom_k64_long_batchnorm_decoder3x3"
#: each raw V2X-ViT -> the raw CoBEVT trained the same way
V2XVIT_COUNTERPARTS = {V2XVIT_RAW: "cobevt_raw", V2XVIT_BASE: FINE_TUNE_BASE, V2XVIT_CONTROL: LONG_CONTROL}


#: Where2comm made as CoBEVT and V2X-ViT are: RAW_EPOCHS from scratch with raw CoBEVT's
#: optimizer (WHERE2COMM_RAW; its hypes file keeps release 3's lr 0.001 for the fine-tune from
#: CoBEVT), BASE_DECAY_STEPS decaying steps (WHERE2COMM_BASE), then BASELINE_ADAPTATION_STEPS
#: decaying steps (WHERE2COMM_LONG, seed 0), evaluated at every WHERE2COMM_CURVE_THRESHOLDS. Each is
#: paired with the raw CoBEVT trained the same way (WHERE2COMM_COUNTERPARTS)
WHERE2COMM_RAW = "where2comm_one_epoch"
WHERE2COMM_BASE = "where2comm_one_epoch_decayed"
WHERE2COMM_LONG = "where2comm_long"
#: point_pillar_cobevt.yaml's learning rate, which WHERE2COMM_RAW trains with
COBEVT_LR = 0.002
#: the report's name of WHERE2COMM_LONG's curve (plot and comparison with ReVQom-S)
WHERE2COMM_CURVE = f"Where2comm trained as CoBEVT (one epoch + {BASE_DECAY_STEPS} + {BASELINE_ADAPTATION_STEPS} steps)"
#: the Where2comm models the rate-accuracy plot leaves out (in the tables only): release 3's curve,
#: superseded by WHERE2COMM_LONG's, and WHERE2COMM_LONG's one-epoch start and base (one threshold each)
WHERE2COMM_OFF_PLOT = ("where2comm", WHERE2COMM_RAW, WHERE2COMM_BASE)
WHERE2COMM_COUNTERPARTS = {WHERE2COMM_RAW: "cobevt_raw", WHERE2COMM_BASE: FINE_TUNE_BASE, WHERE2COMM_LONG: LONG_CONTROL}


#: ReVQom-S and BEST_TRY's codec trained alone (``freeze_network``) for LONGER_STEPS steps
#: against LONGER_CONTROL's network, which stays as it was trained on raw features: what the
#: codec's loss of information costs a network that is not fitted to the codec. Seeds change
#: only the codec's training (its initialisation and the batch order); ``_seed<i>`` as elsewhere
FROZEN_NETWORK_REVQOM = "cobevt_revqom_k64_frozen_network"
FROZEN_NETWORK_BEST_TRY = "cobevt_revqom_k64_frozen_network_batchnorm_decoder3x3"
#: the seeds of every frozen-network codec (FROZEN_NETWORK_BEST_TRY's to hold against LONGER_BEST_TRY's three)
FROZEN_NETWORK_SEEDS = SEEDS
#: BEST_TRY's codec at K=4 (6 bpp) trained the same way (release 17): claim (c) and the K=4 goal
#: without the joint fine-tuning (evaluated with its codes only), over FROZEN_NETWORK_SEEDS too
FROZEN_NETWORK_BEST_TRY_K4 = "cobevt_revqom_k4_frozen_network_batchnorm_decoder3x3"


#: each frozen-network codec by its first stage's name (seed 0): how labels name it, its changes
#: to ReVQom-S's ``revqom`` block, its hypes stem and its evaluations (its second stage's too)
FROZEN_NETWORK_CODECS: dict[str, tuple[str, dict[str, Any], str, tuple[ZooEvaluation, ...]]] = {
    FROZEN_NETWORK_BEST_TRY: (f"ReVQom, {GAP_TRIES[BEST_TRY][1]},", GAP_TRIES[BEST_TRY][2]["revqom"],
                              "point_pillar_cobevt_revqom_k64", (ZooEvaluation(), RAW_MESSAGES)),
    FROZEN_NETWORK_REVQOM: ("ReVQom-S", {}, "point_pillar_cobevt_revqom_k64", (ZooEvaluation(), RAW_MESSAGES)),
    FROZEN_NETWORK_BEST_TRY_K4: (f"ReVQom K=4, {GAP_TRIES[BEST_TRY][1]},", GAP_TRIES[BEST_TRY][2]["revqom"],
                                 BEST_TRY_K_SWEEP["k4"][1], (ZooEvaluation(),)),
}


def frozen_network_entry(first_stage: str, seed: int) -> ZooModel:
    """The codec ``first_stage`` of FROZEN_NETWORK_CODECS (seed ``seed``) trained against
    LONGER_CONTROL's frozen network."""
    change, revqom, stem, evaluations = FROZEN_NETWORK_CODECS[first_stage]
    return fine_tune(seeded_name(first_stage, seed), stem,
                     f"CoBEVT + {change} trained alone, {LONGER_STEPS} steps, against the "
                     f"{LONGER_STEPS}-step control's frozen network, seed {seed}", seed, steps=LONGER_STEPS,
                     base=LONGER_CONTROL, model_args={"revqom": {**revqom, "freeze_network": True}},
                     evaluations=evaluations)


#: the second stage (release 17): each frozen-network codec, fitted alone, then the whole model
#: fine-tuned together SECOND_STAGE_STEPS steps from SECOND_STAGE_LR (a fifth of FINE_TUNE_LR, so
#: that the network adapts to the decoded features without forgetting what it learnt raw): does it
#: recover AP@0.7 (the boxes' placement) and keep the collaboration-only cars? SECOND_STAGE_CONTROL
#: continues LONGER_CONTROL on raw features the same way, so a difference measures the codec, not the steps
SECOND_STAGE_STEPS = 200
SECOND_STAGE_LR = 2e-4
SECOND_STAGE_CONTROL = f"{LONGER_CONTROL}_then_{SECOND_STAGE_STEPS}"
#: each frozen-network codec's second stage, by the first stage's name (seed 0)
SECOND_STAGES = {first: f"{first}_then_joint{SECOND_STAGE_STEPS}" for first in FROZEN_NETWORK_CODECS}


#: The models whose codes the learned context model is measured on (the ``learned`` step,
#: ``revqom-learned-coding`` with its defaults): the best two-stage codec over its seeds.
LEARNED_CODING_MODELS = tuple(seeded_name(SECOND_STAGES[FROZEN_NETWORK_BEST_TRY], seed) for seed in SEEDS)
#: What the ``learned`` step writes into a run folder, published with it.
LEARNED_CODING_FILES = ("context_network.safetensors", "learned_coding.json")
#: the budgets spent on the largest whole-map stage prefix that fits one message (tiles in bundles
#: only when not even stage 0 fits; release 23), network-coded on every seed of
#: LEARNED_CODING_MODELS: what the learned coding buys at equal bytes, against
#: BUNDLED_CONTEXT_STAGES_FILL; run by the ``learned`` step, once the network is fitted. The
#: same fill with the context tables is not evaluated: its whole-map prefixes are
#: CONTEXT_PREFIXES' evaluations (release 21), on every seed
MAP_FILL_NETWORK = tuple(budget_evaluation(b, fill="map", coding="network", bundle_bytes=BUNDLE_BYTES)
                         for b in BUDGETS)
#: the budget curves the rate-accuracy plot draws: PLOTTED_BUDGET_LINK's and, since release 23,
#: MAP_FILL_NETWORK's (the learned coding's whole-map prefixes under the budget)
PLOTTED_BUDGET_LINKS = (PLOTTED_BUDGET_LINK,
                        {key: getattr(MAP_FILL_NETWORK[0], key) for key in BUDGET_LINK_FIELDS})


def second_stage_entry(first_stage: str, seed: int, more: tuple[ZooEvaluation, ...] = ()) -> ZooModel:
    """The frozen-network codec ``first_stage`` (seed ``seed``) fine-tuned with its network
    (SECOND_STAGE_*): the same codec, hypes and evaluations as the first stage (and ``more``)."""
    change, revqom, stem, evaluations = FROZEN_NETWORK_CODECS[first_stage]
    return fine_tune(seeded_name(SECOND_STAGES[first_stage], seed), stem,
                     f"CoBEVT + {change} trained alone, then {SECOND_STAGE_STEPS} steps with the network, "
                     f"seed {seed}", seed, steps=SECOND_STAGE_STEPS, base=seeded_name(first_stage, seed),
                     lr=SECOND_STAGE_LR, model_args={"revqom": dict(revqom)}, evaluations=evaluations + more)


def autoencoder_name(n: int, seed: int = 0) -> str:
    """AUTOENCODER_FROM_BASE's C/``n``, with ``_seed<i>`` for seeds other than 0."""
    return seeded_name(AUTOENCODER_FROM_BASE[n], seed)


#: the fine-tuning seeds of BEST_TRY_K_SWEEP's K=4 (``_seed<i>`` for seeds other than 0)
BEST_TRY_K4_SEEDS = SEEDS


def best_try_k4_name(seed: int) -> str:
    """BEST_TRY_K_SWEEP's K=4, with ``_seed<i>`` for seeds other than 0."""
    return seeded_name(BEST_TRY_K_SWEEP["k4"][0], seed)


#: the zoo, in training order (every init_from comes first; the models the claims need first).
#: Where2comm and the autoencoders without ``_long`` are release 3's: 400 constant-rate steps from
#: the one-epoch raw CoBEVT (not retrained, so their comparisons cross bases). Where2comm fine-tuned from
#: FINE_TUNE_BASE with FINE_TUNE_SCHEDULE (release 5's try) ended at task loss 1.8 and AP@0.5
#: 0.005 (AP@0.3 0.06) at 2 MB: the decay comes too early for a fusion whose first losses are 2000
ZOO: tuple[ZooModel, ...] = (
    ZooModel("cobevt_raw", "point_pillar_cobevt", "CoBEVT, raw features, one epoch", epochs=RAW_EPOCHS),
    fine_tune(FINE_TUNE_BASE, "point_pillar_cobevt",
              f"CoBEVT, raw features, one epoch + {BASE_DECAY_STEPS} decaying steps (the fine-tunes' base)",
              steps=BASE_DECAY_STEPS, base="cobevt_raw"),
    revqom_entry(0),
    control_entry(0),
    own_ego_entry(0),
    fine_tune("no_collaboration", "point_pillar_no_collaboration", "No collaboration (ego only, CoBEVT's network)"),
    *(revqom_entry(seed) for seed in SEEDS[1:]),
    fine_tune("cobevt_revqom_k4", "point_pillar_cobevt_revqom_k4", "CoBEVT + ReVQom (K=4, n_q=3)"),
    *(control_entry(seed) for seed in SEEDS[1:]),
    *(own_ego_entry(seed) for seed in SEEDS[1:]),
    ZooModel("where2comm", "point_pillar_where2comm", "Where2comm", init_from="cobevt_raw", epochs=1,
             steps=BASELINE_ADAPTATION_STEPS, evaluations=where2comm_evaluations(WHERE2COMM_THRESHOLDS)),
    *(ZooModel(f"cobevt_autoencoder_c{n}", "point_pillar_cobevt",
               f"CoBEVT + OpenCOOD autoencoder (C/{n}), from the one-epoch model (release 3)",
               init_from="cobevt_raw", epochs=1, steps=BASELINE_ADAPTATION_STEPS, lr=FINE_TUNE_LR,
               model_args={"compression": n})
      for n in (4, 32)),
    revqom_entry(0, BASELINE_ADAPTATION_STEPS),
    long_control_entry(0),
    revqom_entry(1, BASELINE_ADAPTATION_STEPS),
    own_ego_entry(0, LONG_OWN_EGO, BASELINE_ADAPTATION_STEPS),
    *(revqom_entry(seed, BASELINE_ADAPTATION_STEPS) for seed in SEEDS[2:]),
    *(setting_entry(name, stem, setting, args) for name, stem, setting, args in SETTINGS.values()),
    *(setting_entry(name, stem, change, args,
                    (ZooEvaluation(), ENTROPY, CONTEXT, *BUDGET_EVALUATIONS, *STAGES_FILL, *BUNDLED_CONTEXT_STAGES_FILL,
                     *CONTEXT_PREFIXES) if name == BEST_TRY else (ZooEvaluation(),))
      for name, (stem, change, args) in GAP_TRIES.items()),
    fine_tune(LONGER_REVQOM, "point_pillar_cobevt_revqom_k64",
              f"CoBEVT + ReVQom-S, {LONGER_STEPS} fine-tuning steps, seed 0", steps=LONGER_STEPS,
              evaluations=(ZooEvaluation(), ENTROPY, BYPASS, RAW_MESSAGES)),
    fine_tune(LONGER_CONTROL, "point_pillar_cobevt",
              f"CoBEVT, raw features, {LONGER_STEPS} fine-tuning steps (control), seed 0", steps=LONGER_STEPS),
    fine_tune(LONG_NO_COLLABORATION, "point_pillar_no_collaboration",
              f"No collaboration (ego only, CoBEVT's network), {BASELINE_ADAPTATION_STEPS} fine-tuning steps",
              steps=BASELINE_ADAPTATION_STEPS),
    *(best_try_entry(seed) for seed in SEEDS[1:]),
    *(best_try_entry(seed, LONGER_STEPS) for seed in LONGER_BEST_TRY_SEEDS),
    *(setting_entry(name, stem, f"{k}, {GAP_TRIES[BEST_TRY][1]}", GAP_TRIES[BEST_TRY][2])
      for name, stem, k in BEST_TRY_K_SWEEP.values()),
    *(fine_tune(autoencoder_name(n, seed), "point_pillar_cobevt", f"CoBEVT + OpenCOOD autoencoder (C/{n}), "
                f"{BASELINE_ADAPTATION_STEPS} fine-tuning steps" + (f", seed {seed}" if seed else ""), seed,
                steps=BASELINE_ADAPTATION_STEPS, model_args={"compression": n})
      for n in AUTOENCODER_FROM_BASE for seed in (AUTOENCODER_SEEDS if n in AUTOENCODER_SEEDED else SEEDS[:1])),
    *(setting_entry(best_try_k4_name(seed), BEST_TRY_K_SWEEP["k4"][1],
                    f"{BEST_TRY_K_SWEEP['k4'][2]}, {GAP_TRIES[BEST_TRY][1]}", GAP_TRIES[BEST_TRY][2], seed=seed)
      for seed in BEST_TRY_K4_SEEDS[1:]),
    ZooModel(V2XVIT_RAW, "point_pillar_transformer", "V2X-ViT, raw features, one epoch", epochs=RAW_EPOCHS),
    fine_tune(V2XVIT_BASE, "point_pillar_transformer",
              f"V2X-ViT, raw features, one epoch + {BASE_DECAY_STEPS} decaying steps (its fine-tunes' base)",
              steps=BASE_DECAY_STEPS, base=V2XVIT_RAW),
    fine_tune(V2XVIT_CONTROL, "point_pillar_transformer",
              f"V2X-ViT, raw features, {BASELINE_ADAPTATION_STEPS} fine-tuning steps (control), seed 0",
              steps=BASELINE_ADAPTATION_STEPS, base=V2XVIT_BASE),
    fine_tune(V2XVIT_REVQOM, "point_pillar_transformer_revqom_k64",
              f"V2X-ViT + ReVQom-S, {BASELINE_ADAPTATION_STEPS} fine-tuning steps, seed 0",
              steps=BASELINE_ADAPTATION_STEPS, base=V2XVIT_BASE, evaluations=(ZooEvaluation(), ENTROPY)),
    fine_tune(V2XVIT_BEST_TRY, "point_pillar_transformer_revqom_k64",
              f"V2X-ViT + ReVQom-S, {GAP_TRIES[BEST_TRY][1]}, {BASELINE_ADAPTATION_STEPS} fine-tuning steps, seed 0",
              steps=BASELINE_ADAPTATION_STEPS, base=V2XVIT_BASE, model_args=GAP_TRIES[BEST_TRY][2]),
    ZooModel(WHERE2COMM_RAW, "point_pillar_where2comm", "Where2comm, one epoch", epochs=RAW_EPOCHS, lr=COBEVT_LR),
    fine_tune(WHERE2COMM_BASE, "point_pillar_where2comm",
              f"Where2comm, one epoch + {BASE_DECAY_STEPS} decaying steps", steps=BASE_DECAY_STEPS,
              base=WHERE2COMM_RAW),
    fine_tune(WHERE2COMM_LONG, "point_pillar_where2comm",
              f"Where2comm, one epoch + {BASE_DECAY_STEPS} + {BASELINE_ADAPTATION_STEPS} decaying steps",
              steps=BASELINE_ADAPTATION_STEPS, base=WHERE2COMM_BASE,
              evaluations=where2comm_evaluations(WHERE2COMM_CURVE_THRESHOLDS)),
    *(long_control_entry(seed) for seed in LONG_CONTROL_SEEDS[1:]),
    *(frozen_network_entry(FROZEN_NETWORK_REVQOM, seed) for seed in FROZEN_NETWORK_SEEDS),
    *(frozen_network_entry(FROZEN_NETWORK_BEST_TRY, seed) for seed in FROZEN_NETWORK_SEEDS),
    fine_tune(SECOND_STAGE_CONTROL, "point_pillar_cobevt",
              f"CoBEVT, raw features, {LONGER_STEPS} + {SECOND_STAGE_STEPS} steps (the second stage's control), seed 0",
              steps=SECOND_STAGE_STEPS, base=LONGER_CONTROL, lr=SECOND_STAGE_LR),
    *(second_stage_entry(FROZEN_NETWORK_BEST_TRY, seed, best_second_stage_evaluations(seed)) for seed in FROZEN_NETWORK_SEEDS),
    *(second_stage_entry(FROZEN_NETWORK_REVQOM, seed) for seed in FROZEN_NETWORK_SEEDS),
    *(frozen_network_entry(FROZEN_NETWORK_BEST_TRY_K4, seed) for seed in FROZEN_NETWORK_SEEDS),
    *(second_stage_entry(FROZEN_NETWORK_BEST_TRY_K4, seed, (CONTEXT,) if seed == 0 else ())
      for seed in FROZEN_NETWORK_SEEDS),
    *(setting_entry(seeded_name(name, seed), stem, setting, args, seed=seed)
      for name, stem, setting, args in (SETTINGS[role] for role in SEEDED_SETTINGS) for seed in SETTING_SEEDS[1:]),
)


def long_references() -> dict[str, str]:
    """Each model fine-tuned from FINE_TUNE_BASE for BASELINE_ADAPTATION_STEPS -> LONG_CONTROL, for
    LONGER_STEPS -> LONGER_CONTROL, and from V2XVIT_BASE -> V2XVIT_CONTROL, so that a paired
    difference compares one network at equal fine-tuning lengths (with the same seed's control,
    ``_seed<i>``, where the zoo has one); CoBEVT's controls -> the control of the next shorter
    length (CONTROL, LONG_CONTROL; the same seed's); each raw V2X-ViT -> the CoBEVT
    made the same way (V2XVIT_COUNTERPARTS: the fusion's difference at equal training), and so
    each Where2comm (WHERE2COMM_COUNTERPARTS; WHERE2COMM_LONG's curve is paired in its own table);
    the frozen-network codecs -> LONGER_CONTROL, and their second stage -> SECOND_STAGE_CONTROL."""
    controls = {(FINE_TUNE_BASE, BASELINE_ADAPTATION_STEPS): (LONG_CONTROL, CONTROL),
                (FINE_TUNE_BASE, LONGER_STEPS): (LONGER_CONTROL, LONG_CONTROL),
                (LONGER_CONTROL, LONGER_STEPS): (LONGER_CONTROL, None),  # the frozen-network codecs
                (LONGER_CONTROL, SECOND_STAGE_STEPS): (SECOND_STAGE_CONTROL, LONGER_CONTROL),
                **{(seeded_name(first, seed), SECOND_STAGE_STEPS): (SECOND_STAGE_CONTROL, None)
                   for first in SECOND_STAGES for seed in FROZEN_NETWORK_SEEDS},
                (V2XVIT_BASE, BASELINE_ADAPTATION_STEPS): (V2XVIT_CONTROL, None)}
    known = zoo_by_name()
    seeded = lambda name, seed: seeded_name(name, seed) if seeded_name(name, seed) in known else name  # noqa: E731
    references = {}
    for entry in ZOO:
        control, shorter = controls.get((entry.init_from, entry.steps), (None, None))
        if control is None:
            continue
        own_control = seeded(control, entry.seed)
        reference = (shorter and seeded(shorter, entry.seed)) if entry.name == own_control else own_control
        if reference:
            references[entry.name] = reference
    return {**references, **V2XVIT_COUNTERPARTS, **WHERE2COMM_COUNTERPARTS}


def zoo_by_name() -> dict[str, ZooModel]:
    return {entry.name: entry for entry in ZOO}


def zoo_hypes(entry: ZooModel, data: Path, runs: Path) -> tuple[Path, int]:
    """The entry's hypes file (its stem with ``model_args`` applied) under ``runs/hypes``; and its epochs."""
    path, epochs = prepare_hypes(entry.stem, data, runs / "hypes", name=entry.name)
    if entry.model_args or entry.lr or entry.schedule:
        hypes = load_hypes(path)
        hypes["name"] = f"synthetic_{entry.name}"
        args = hypes["model"]["args"]
        for key, value in entry.model_args.items():
            args[key] = {**args.get(key, {}), **value} if isinstance(value, dict) else value
        if entry.lr:
            hypes["optimizer"]["lr"] = entry.lr
        if entry.schedule:
            hypes["lr_scheduler"] = dict(entry.schedule)
        save_hypes(hypes, path)
    return path, entry.epochs or epochs


def train_zoo(entries: list[ZooModel], data: Path, runs: Path, device: str, num_workers: int) -> list[str]:
    """Train (or resume, or skip) every entry, recording each run's wall time in ``zoo_run.json``;
    the names of the entries trained (not skipped)."""
    trained_names = []
    for entry in entries:
        hypes_path, epochs = zoo_hypes(entry, data, runs)
        model_dir = runs / entry.name
        init_from = runs / entry.init_from if entry.init_from else None
        if init_from is not None and not list(init_from.glob("net_epoch*.pth")):
            raise UsageError(f"{entry.name} is fine-tuned from {entry.init_from}, which is not trained in {runs}")
        start = time.perf_counter()
        trained = train_model(hypes_path, model_dir, epochs, device, init_from, num_workers,
                              validate=entry.init_from is None,
                              max_batches=entry.steps, seed=entry.seed, tag="[zoo]")
        if trained:
            trained_names.append(entry.name)
            record_path = model_dir / "zoo_run.json"
            earlier = json.loads(record_path.read_text()) if record_path.is_file() else {"seconds": 0.0}
            record = {"seconds": earlier["seconds"] + time.perf_counter() - start, "epochs": epochs,
                      "steps_per_epoch": entry.steps, "seed": entry.seed, "init_from": entry.init_from,
                      "device": device or "default", "machine": machine_description()}
            record_path.write_text(json.dumps(record, indent=2))
    return trained_names


def machine_description() -> str:
    """CPU model and core count (or the CUDA device) of this machine, for the recipes."""
    import torch

    if torch.cuda.is_available():
        return f"{torch.cuda.get_device_name(0)} (CUDA)"
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{cpu}, {os.cpu_count()} cores, torch {torch.__version__}"


def evaluate_zoo(entries: list[ZooModel], data: Path, runs: Path, device: str, num_workers: int,
                 max_frames: int | None = None, tags: set[str] | None = None) -> list[dict[str, Any]]:
    """Every evaluation of every entry on ``data/test`` (cached by summary; redone when made on
    other data, at another score threshold or with other visibility subsets), or those whose
    tag is in ``tags`` (``""`` the plain one); the summaries, labelled."""
    from ..opencood import inference
    from ..opencood.metrics import VISIBILITY_SUBSETS_VERSION

    summaries = []
    for entry in entries:
        model_dir = runs / entry.name
        for evaluation in (e for e in entry.evaluations if tags is None or e.tag in tags):
            path = model_dir / (f"eval_summary_{evaluation.tag}.json" if evaluation.tag else "eval_summary.json")
            summary = json.loads(path.read_text()) if path.is_file() else None
            stale = summary is None or summary.get("dataset") != str(data / "test") or \
                summary.get("score_threshold") != evaluation.score_threshold or \
                summary.get("visibility_subsets_version") != VISIBILITY_SUBSETS_VERSION or \
                summary.get("context_network_digest", "") != _context_network_digest(model_dir, summary)
            if stale or max_frames is not None:
                print(f"[zoo] evaluating {entry.name} {evaluation.tag or ''}".rstrip())
                link = evaluation.link()
                summary = inference.evaluate(str(model_dir), dataset_dir=str(data / "test"), max_frames=max_frames,
                                             num_workers=num_workers, device_name=device, link=link,
                                             table_frames=evaluation.table_frames, tag=evaluation.tag,
                                             comm_thre=evaluation.comm_thre, bypass_codec=evaluation.bypass_codec,
                                             score_threshold=evaluation.score_threshold)
            summaries.append({**summary, "zoo_name": entry.name, "label": entry.label, "tag": evaluation.tag})
    return summaries


def _context_network_digest(model_dir: Path, summary: dict[str, Any]) -> str:
    """The hex digest of the context network an evaluation summary's messages were coded
    with, as it is now on disk ("" for a summary without one, or when the file is gone)."""
    from ..bitstream import CodebookFileError, load_context_network

    path = summary.get("context_network")
    if not path:
        return ""
    try:
        return load_context_network(model_dir / Path(path).name)[0].digest.hex()
    except (OSError, CodebookFileError):
        return ""


def measure_learned_codings(entries: list[ZooModel], data: Path, runs: Path, num_workers: int) -> list[dict[str, Any]]:
    """The learned context model (``revqom-learned-coding``, default options) on each entry of
    :data:`LEARNED_CODING_MODELS`, redone when its summary is missing or was made on other
    data, and with the network trained again when it was made by another recipe; the
    summaries (``revqom-zoo --steps learned`` then evaluates the network-coded messages:
    :func:`evaluate_zoo` on :func:`learned_coding_entries`, which redoes those made with
    another network)."""
    from . import learned_coding

    summaries = []
    for entry in learned_coding_entries(entries):
        model_dir = runs / entry.name
        path = model_dir / learned_coding.RESULT_FILE
        summary = json.loads(path.read_text()) if path.is_file() else None
        other_recipe = summary is not None and not learned_coding.made_by_the_default_recipe(summary)
        if summary is None or other_recipe or summary.get("test_dir") != str(data / "test"):
            print(f"[zoo] learned coding {entry.name}" + (" (a network of another recipe: trained again)"
                                                          if other_recipe else ""))
            summary = learned_coding.measure(learned_coding.parse_args(
                [str(model_dir), "--data", str(data), "--num_workers", str(num_workers),
                 *(["--retrain"] if other_recipe else [])]))
        summaries.append(summary)
    return summaries


def learned_coding_entries(entries: list[ZooModel]) -> list[ZooModel]:
    """The entries of :data:`LEARNED_CODING_MODELS`, each with the ``learned`` step's
    evaluations (:data:`MAP_FILL_NETWORK`) in place of its own."""
    return [replace(e, evaluations=MAP_FILL_NETWORK)
            for e in entries if e.name in LEARNED_CODING_MODELS]


def publish(entries: list[ZooModel], data: Path, runs: Path, zoo: Path) -> None:
    """Copy each trained entry's files into ``zoo/<name>/`` and write ``zoo/README.md`` (every
    entry of :data:`ZOO` with a folder there, so publishing a subset keeps the others listed)."""
    from ..opencood.inference import frame_matches_file

    for entry in entries:
        source, target = runs / entry.name, zoo / entry.name
        epochs = trained_epochs(source)
        checkpoint = source / f"net_epoch{epochs}.pth"
        if not checkpoint.is_file():
            raise UsageError(f"{entry.name} is not trained: no {checkpoint}")
        if target.is_dir():
            shutil.rmtree(target)  # a republished model replaces every file of its earlier release
        target.mkdir(parents=True)
        config = load_yaml_file(source / "config.yaml")
        config["root_dir"], config["validate_dir"] = f"{DEFAULT_DATA}/train", f"{DEFAULT_DATA}/validate"
        save_yaml_file(config, target / "config.yaml")
        shutil.copy2(checkpoint, target / checkpoint.name)
        for pattern in ("events.out.tfevents.*", "zoo_run.json", *LEARNED_CODING_FILES):
            for path in source.glob(pattern):
                shutil.copy2(path, target / path.name)
        for summary in source.glob("eval_summary*.json"):  # with its current match record only
            shutil.copy2(summary, target / summary.name)
            frames = frame_matches_file(source, summary.stem.removeprefix("eval_summary").lstrip("_"))
            if frames.is_file():
                shutil.copy2(frames, target / frames.name)
        protocol = source / "data_protocol.yaml"  # a run folder refilled from zoo/ keeps its copy, else the data's
        protocol = protocol if protocol.is_file() else data / "data_protocol.yaml"
        if protocol.is_file():
            shutil.copy2(protocol, target / "data_protocol.yaml")
        save_yaml_file(recipe(entry, epochs, source), target / "recipe.yaml")
    (zoo / "README.md").write_text(zoo_readme([entry for entry in ZOO if (zoo / entry.name).is_dir()], zoo))


def trained_epochs(model_dir: Path) -> int:
    """The epochs of a finished zoo run, as its ``zoo_run.json`` (written when training ends) records."""
    record_path = model_dir / "zoo_run.json"
    if not record_path.is_file():
        raise UsageError(f"{model_dir.name} is not trained: no {record_path} (revqom-zoo --steps train)")
    return int(json.loads(record_path.read_text())["epochs"])


def recipe(entry: ZooModel, epochs: int, source: Path) -> dict[str, Any]:
    """How the entry was made: the command that retrains it alone, and what the run recorded."""
    command = ["revqom-train", "--hypes_yaml", f"runs/zoo/hypes/{entry.name}.yaml", "--out", f"runs/zoo/{entry.name}",
               "--epochs", str(epochs), "--seed", str(entry.seed), "--num_workers", "1"]
    if entry.steps:
        command += ["--max_batches", str(entry.steps)]
    if entry.init_from:
        command += ["--init_from", f"runs/zoo/{entry.init_from}", "--no_validation"]
    run = json.loads((source / "zoo_run.json").read_text()) if (source / "zoo_run.json").is_file() else {}
    return {"name": entry.name, "label": entry.label, "hypes": f"hypes_yaml/synthetic/{entry.stem}.yaml",
            "model_args": dict(entry.model_args), "init_from": entry.init_from, "epochs": epochs,
            "steps_per_epoch": entry.steps, "seed": entry.seed, "lr": entry.lr,
            "lr_scheduler": dict(entry.schedule) if entry.schedule else None,
            "data": f"{DEFAULT_DATA} (revqom-make-data --preset zoo)",
            "command": " ".join(command), "make": f"revqom-zoo --only {entry.name}",
            "train_seconds": run.get("seconds"), "machine": run.get("machine")}


def zoo_readme(entries: list[ZooModel], zoo: Path) -> str:
    """The zoo's index: each model with its test-split AP (95 % interval), bytes and training time."""
    lines = ["# Model zoo of the synthetic benchmark", "",
             "Written by `revqom-zoo` (`make zoo` retrains everything: data, training, evaluation). Each folder "
             "holds `config.yaml`, the checkpoint, the test-split evaluations, the tensorboard log, the data "
             "protocol and `recipe.yaml` (command, seed, steps, wall time, machine). AP on the 300 test frames "
             "of `revqom-make-data --preset zoo`, with the 95 % bootstrap interval over frames, at the "
             f"post-processor's confidence threshold {EVALUATION_SCORE_THRESHOLD:g} (`revqom-infer "
             f"--score_threshold {EVALUATION_SCORE_THRESHOLD:g}`).", "",
             "| model | what | bytes/agent/frame | AP@0.5 [95 % interval] | AP@0.7 | train time |",
             "|---|---|---|---|---|---|"]
    for entry in entries:
        folder = zoo / entry.name
        summary_path = folder / "eval_summary.json"
        if not summary_path.is_file():
            summary_path = next(iter(sorted(folder.glob("eval_summary_*.json"))), summary_path)
        summary = json.loads(summary_path.read_text()) if summary_path.is_file() else {}
        run = load_yaml_file(folder / "recipe.yaml") if (folder / "recipe.yaml").is_file() else {}
        interval = summary.get("ap50_ci95") or [None, None]
        seconds = run.get("train_seconds")
        lines.append(f"| `{entry.name}` | {entry.label} | {format_value(summary.get('bytes_per_agent_frame'), '.0f')} | "
                     f"{format_value(summary.get('ap50'), '.3f')} [{format_value(interval[0], '.3f')}, "
                     f"{format_value(interval[1], '.3f')}] | {format_value(summary.get('ap70'), '.3f')} | "
                     f"{'-' if seconds is None else f'{seconds / 60:.0f} min'} |")
    return "\n".join(lines) + "\n"


def parse_args(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="revqom-zoo", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--data", default=DEFAULT_DATA, help="the zoo data (revqom-make-data --preset zoo --out DATA)")
    parser.add_argument("--runs", default="runs/zoo", help="training folders")
    parser.add_argument("--zoo", default="zoo", help="where publish copies the models")
    parser.add_argument("--report_dir", default="results/zoo", help="where report writes zoo_results.md and plots")
    parser.add_argument("--only", default="", help=f"comma-separated subset of {','.join(zoo_by_name())}")
    parser.add_argument("--steps", default=",".join(STEPS), help=f"comma-separated subset of {','.join(STEPS)}")
    parser.add_argument("--max_frames", type=int, help="evaluate the first N test frames only (not cached)")
    parser.add_argument("--tags", help="comma-separated evaluations to run ('plain', 'entropy', 'thre0.01' ...; "
                                       "default all)")
    parser.add_argument("--device", default="", help="cpu, cuda or cuda:N (default: cuda:0 when available, else cpu)")
    parser.add_argument("--num_workers", type=int, default=1, help="DataLoader workers (default 1)")
    args = parser.parse_args(argv)
    known = zoo_by_name()
    args.entries = [known[n] for n in args.only.split(",") if n] if args.only else list(ZOO)
    unknown = [n for n in args.only.split(",") if n and n not in known] + \
              [s for s in args.steps.split(",") if s not in STEPS]
    if unknown:
        parser.error(f"unknown: {', '.join(unknown)}")
    return args


def evaluation_line(summary: dict[str, Any]) -> str:
    """One evaluation's progress line: the model, the tag, AP@0.5 with its interval, the bytes."""
    return (f"[zoo] {summary['zoo_name']} {summary['tag']}: AP@0.5 {format_value(summary.get('ap50'), '.3f')} "
            f"{summary.get('ap50_ci95')}, {format_value(summary.get('bytes_per_agent_frame'), '.0f')} "
            "bytes/agent/frame")


def main(argv: list[str] | None = None) -> int:
    """``revqom-zoo``; user errors end in one line (exit 2)."""
    return run_tool("revqom-zoo", zoo_main, argv)


def zoo_main(argv: list[str]) -> int:
    from ..opencood.shims import require_opencood

    args = parse_args(argv)
    require_opencood()
    data, runs, zoo = Path(args.data), Path(args.runs), Path(args.zoo)
    steps = args.steps.split(",")
    if not (data / "test").is_dir() and set(steps) - {"report"}:
        raise UsageError(f"no zoo data in {data}: revqom-make-data --preset zoo --out {data}")
    if "train" in steps:
        train_zoo(args.entries, data, runs, args.device, args.num_workers)
    if "evaluate" in steps:
        tags = None if args.tags is None else {"" if t == "plain" else t for t in args.tags.split(",")}
        for s in evaluate_zoo(args.entries, data, runs, args.device, args.num_workers, args.max_frames, tags):
            print(evaluation_line(s))
    if "learned" in steps:
        for s in measure_learned_codings(args.entries, data, runs, args.num_workers):
            rate = s["rates"]["network"]
            print(f"[zoo] {s['model_dir']} learned coding: {rate['bits_per_pixel']:.2f} bpp, "
                  f"{rate['bytes_per_map']:.0f} bytes a map")
        for s in evaluate_zoo(learned_coding_entries(args.entries), data, runs, args.device, args.num_workers,
                              args.max_frames):
            print(evaluation_line(s))
    if "publish" in steps:
        publish(args.entries, data, runs, zoo)
        print(f"[zoo] published {len(args.entries)} models into {zoo}")
    if "report" in steps:
        from .zoo_report import Recipe, write_report

        controls = [control_name(seed) for seed in SEEDS]
        long_revqom = [long_revqom_name(seed) for seed in SEEDS]
        long_controls = [long_control_name(seed) for seed in LONG_CONTROL_SEEDS]
        best_tries = [best_try_name(seed) for seed in SEEDS]
        longer_best_tries = [best_try_name(seed, LONGER_STEPS) for seed in LONGER_BEST_TRY_SEEDS]
        best_try_k4 = [best_try_k4_name(seed) for seed in BEST_TRY_K4_SEEDS]
        first_stages = {first: [seeded_name(first, seed) for seed in FROZEN_NETWORK_SEEDS] for first in SECOND_STAGES}
        frozen_revqom, frozen_best_tries, frozen_k4 = (first_stages[first] for first in (
            FROZEN_NETWORK_REVQOM, FROZEN_NETWORK_BEST_TRY, FROZEN_NETWORK_BEST_TRY_K4))
        frozen = f"trained alone against the {LONGER_STEPS}-step control's frozen network"
        second_stages = {first: [seeded_name(SECOND_STAGES[first], seed) for seed in FROZEN_NETWORK_SEEDS]
                         for first in SECOND_STAGES}
        second_stage = f"trained alone, then {SECOND_STAGE_STEPS} steps with the network"
        codec_names = {FROZEN_NETWORK_REVQOM: "ReVQom-S", FROZEN_NETWORK_BEST_TRY: "BatchNorm + 3x3 decoder",
                       FROZEN_NETWORK_BEST_TRY_K4: "K=4, BatchNorm + 3x3 decoder"}
        families = {"control (raw, the same fine-tuning)": controls,
                    "ReVQom-S": [revqom_name(seed) for seed in SEEDS],
                    "ReVQom-S, the ego keeps its own features": [own_ego_name(seed) for seed in SEEDS],
                    f"control (raw), {BASELINE_ADAPTATION_STEPS} steps": long_controls,
                    f"ReVQom-S, {BASELINE_ADAPTATION_STEPS} steps": long_revqom,
                    f"ReVQom-S, the ego keeps its own features, {BASELINE_ADAPTATION_STEPS} steps": [LONG_OWN_EGO],
                    f"ReVQom-S + BatchNorm + 3x3 decoder, {BASELINE_ADAPTATION_STEPS} steps": best_tries,
                    f"ReVQom-S + BatchNorm + 3x3 decoder, {LONGER_STEPS} steps": longer_best_tries,
                    f"ReVQom K=4 + BatchNorm + 3x3 decoder, {BASELINE_ADAPTATION_STEPS} steps": best_try_k4,
                    f"ReVQom-S, {frozen}": frozen_revqom,
                    f"ReVQom-S + BatchNorm + 3x3 decoder, {frozen}": frozen_best_tries,
                    f"ReVQom K=4 + BatchNorm + 3x3 decoder, {frozen}": frozen_k4,
                    f"control (raw), {LONGER_STEPS} + {SECOND_STAGE_STEPS} steps": [SECOND_STAGE_CONTROL],
                    f"ReVQom-S, {second_stage}": second_stages[FROZEN_NETWORK_REVQOM],
                    f"ReVQom-S + BatchNorm + 3x3 decoder, {second_stage}": second_stages[FROZEN_NETWORK_BEST_TRY],
                    f"ReVQom K=4 + BatchNorm + 3x3 decoder, {second_stage}": second_stages[FROZEN_NETWORK_BEST_TRY_K4],
                    **{f"OpenCOOD autoencoder C/{n}, {BASELINE_ADAPTATION_STEPS} steps":
                       [autoencoder_name(n, seed) for seed in AUTOENCODER_SEEDS] for n in AUTOENCODER_SEEDED}}
        recipes = {f"{FINE_TUNE_STEPS} fine-tuning steps": Recipe([revqom_name(seed) for seed in SEEDS], controls,
                                                                  "no_collaboration", k4="cobevt_revqom_k4"),
                   f"{BASELINE_ADAPTATION_STEPS} fine-tuning steps": Recipe(long_revqom, long_controls,
                                                                            LONG_NO_COLLABORATION, **LONG_SETTINGS,
                                                                            tries=tuple(GAP_TRIES),
                                                                            seeded_settings=seeded_settings()),
                   f"{BASELINE_ADAPTATION_STEPS} fine-tuning steps, BatchNorm + 3x3 decoder (not in the paper)":
                       Recipe(best_tries, long_controls, k4_seeds=best_try_k4,
                              **{role: name for role, (name, *_) in BEST_TRY_K_SWEEP.items()}),
                   f"{LONGER_STEPS} fine-tuning steps": Recipe([LONGER_REVQOM], [LONGER_CONTROL],
                                                               tries=(LONGER_BEST_TRY,)),
                   f"{LONGER_STEPS} fine-tuning steps, BatchNorm + 3x3 decoder (not in the paper)":
                       Recipe(longer_best_tries, [LONGER_CONTROL]),
                   f"{BASELINE_ADAPTATION_STEPS} fine-tuning steps, V2X-ViT":
                       Recipe([V2XVIT_REVQOM], [V2XVIT_CONTROL], tries=(V2XVIT_BEST_TRY,)),
                   f"{LONGER_STEPS} steps, the codec {frozen}":
                       Recipe(frozen_revqom, [LONGER_CONTROL], tries=(FROZEN_NETWORK_BEST_TRY,)),
                   f"{LONGER_STEPS} steps, BatchNorm + 3x3 decoder {frozen}":
                       Recipe(frozen_best_tries, [LONGER_CONTROL], k4_seeds=frozen_k4),
                   f"{LONGER_STEPS} + {SECOND_STAGE_STEPS} steps, the codec {second_stage}":
                       Recipe(second_stages[FROZEN_NETWORK_REVQOM], [SECOND_STAGE_CONTROL],
                              tries=(SECOND_STAGES[FROZEN_NETWORK_BEST_TRY],)),
                   f"{LONGER_STEPS} + {SECOND_STAGE_STEPS} steps, BatchNorm + 3x3 decoder {second_stage}":
                       Recipe(second_stages[FROZEN_NETWORK_BEST_TRY], [SECOND_STAGE_CONTROL],
                              k4_seeds=second_stages[FROZEN_NETWORK_BEST_TRY_K4])}
        matched = {f"BatchNorm + 3x3 decoder against ReVQom-S, {BASELINE_ADAPTATION_STEPS} fine-tuning steps":
                   (best_tries, long_revqom),
                   f"K=4 with BatchNorm + 3x3 decoder against the paper's ReVQom-S (K=64), "
                   f"{BASELINE_ADAPTATION_STEPS} fine-tuning steps": (best_try_k4, long_revqom),
                   f"V2X-ViT + ReVQom-S against raw V2X-ViT, {BASELINE_ADAPTATION_STEPS} fine-tuning steps":
                   ([V2XVIT_REVQOM], [V2XVIT_CONTROL]),
                   f"The codec {frozen} against the codec fine-tuned with the network, {LONGER_STEPS} steps: "
                   "ReVQom-S": (frozen_revqom, [LONGER_REVQOM]),
                   f"The codec {frozen} against the codec fine-tuned with the network, {LONGER_STEPS} steps: "
                   "BatchNorm + 3x3 decoder": (frozen_best_tries, longer_best_tries),
                   f"The codec {frozen} against that control, whose network it keeps: ReVQom-S":
                   (frozen_revqom, [LONGER_CONTROL] * len(frozen_revqom)),
                   f"The codec {frozen} against that control, whose network it keeps: BatchNorm + 3x3 decoder":
                   (frozen_best_tries, [LONGER_CONTROL] * len(frozen_best_tries)),
                   f"The codec {frozen} against that control, whose network it keeps: K=4, BatchNorm + 3x3 decoder":
                   (frozen_k4, [LONGER_CONTROL] * len(frozen_k4)),
                   f"K=4 against K=64, both BatchNorm + 3x3 decoder {frozen}":
                   (frozen_k4, frozen_best_tries),
                   **{f"The codec {second_stage}, against the codec trained alone (its first stage): "
                      f"{codec_names[first]}": (names, first_stages[first])
                      for first, names in second_stages.items()},
                   **{f"The codec {second_stage}, against the control continued as long on raw features: "
                      f"{codec_names[first]}": (names, [SECOND_STAGE_CONTROL] * len(names))
                      for first, names in second_stages.items()}}
        curves = {f"OpenCOOD autoencoder, {BASELINE_ADAPTATION_STEPS} steps from the base":
                  list(AUTOENCODER_FROM_BASE.values()),
                  f"V2X-ViT, {BASELINE_ADAPTATION_STEPS} steps (raw, + ReVQom-S)": [V2XVIT_CONTROL, V2XVIT_REVQOM],
                  WHERE2COMM_CURVE: [WHERE2COMM_LONG]}
        where2comm_curves = {"release 3 (from the one-epoch CoBEVT)": ("where2comm", None),
                             WHERE2COMM_CURVE: (WHERE2COMM_LONG, WHERE2COMM_COUNTERPARTS[WHERE2COMM_LONG])}
        path = write_report(zoo, Path(args.report_dir), {entry.name: entry.label for entry in ZOO},
                            controls, families, long_references(), recipes, matched, curves, where2comm_curves,
                            left_off_plot=WHERE2COMM_OFF_PLOT, budget_curve=WHERE2COMM_LONG,
                            budget_curve_links=PLOTTED_BUDGET_LINKS, prefix_curve_coding=CONTEXT.coding,
                            budget_seeds={codec_names[FROZEN_NETWORK_BEST_TRY] + f", {second_stage}": (
                                second_stages[FROZEN_NETWORK_BEST_TRY],
                                [*((stages.tag, budget_evaluation(stages.max_bytes).tag) for stages in STAGES_FILL),
                                 *((coded.tag, budget_evaluation(coded.max_bytes, fill="stages").tag)
                                   for coded in BUNDLED_CONTEXT_STAGES_FILL),
                                 *((learned.tag, coded.tag)
                                   for learned, coded in zip(MAP_FILL_NETWORK, BUNDLED_CONTEXT_STAGES_FILL))])})
        print(f"[zoo] wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
