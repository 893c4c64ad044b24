"""The zoo's evidence: main table with intervals, rate-accuracy plot of every family, claims.

Reads the published zoo (``zoo/<name>/eval_summary*.json`` and ``eval_frames*.json[.gz]``) and
writes ``OUT/zoo_results.md`` and ``OUT/rate_accuracy.png`` (``revqom-zoo --steps report``).
Differences between two models are paired: both are recomputed on the same resampled test
frames (:func:`~revqom_plugin.opencood.metrics.paired_bootstrap_difference`), so an interval
that excludes 0 is a difference larger than the spread over test frames.
"""

from __future__ import annotations

import json
import statistics
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any, NamedTuple, TypeVar

import numpy as np

from ..opencood.inference import frame_matches_file, read_frame_matches
from ..opencood.metrics import COLLAB_ONLY, VISIBILITY_SUBSETS_VERSION, bootstrap_draws, paired_interval
from ..plots import rate_accuracy_plot
from .compare import format_value

#: tolerances of the paper's claims as the issue states them (AP@0.5 points, as fractions)
REVQOM_S_TOLERANCE = 0.02
LOW_RATE_TOLERANCE = 0.08  # claim (c): K = 4 and K = 16 (6 and 12 bpp)
SEED_STD_LIMIT = 0.015
#: a paired AP difference: (value, low, high) of its 95 % interval, as fractions
Difference = tuple[float, float, float]
#: what :func:`_every_seed` tells (words, a verdict ...)
Outcome = TypeVar("Outcome")
#: the ReVQom-S fine-tuning seeds of the zoo
REVQOM_S_SEEDS = ("cobevt_revqom_k64_seed0", "cobevt_revqom_k64_seed1", "cobevt_revqom_k64_seed2")
#: ReVQom-S whose ego keeps its own features, the same seeds
OWN_EGO_SEEDS = tuple(name.replace("_seed", "_own_ego_seed") for name in REVQOM_S_SEEDS)
#: the tags of the evaluations with the codec bypassed (``experiments.zoo.BYPASS``: every map raw)
#: and with the collaborators' maps raw (``experiments.zoo.RAW_MESSAGES``)
BYPASS_TAG = "bypass"
RAW_MESSAGES_TAG = "raw_messages"
#: evaluations the rate-accuracy plot leaves out as points of their own: entropy-coded ones (the
#: plain one stands for the model; a context-coded one starts its prefix curve, see plot_points)
#: and those with the codec bypassed (raw features: not a rate of the codec)
UNPLOTTED_TAGS = ("entropy", "context", BYPASS_TAG, RAW_MESSAGES_TAG)
#: the issue's bytes goal: ReVQom-S at Where2comm's best AP with at most this share of its bytes
WHERE2COMM_BYTES_SHARE = 0.1


@dataclass
class Evaluation:
    """One evaluation of one zoo model: its summary and (when published) every frame's matches."""

    name: str
    tag: str
    summary: dict[str, Any]
    folder: Path
    _draws: dict[tuple[str, float], tuple[float, np.ndarray]] = field(default_factory=dict, repr=False)

    @cached_property
    def matches(self) -> dict[str, dict[float, list]]:
        """The per-frame match record, read once (every paired difference uses it); without the
        collaboration-only subset when the evaluation predates its current rule (:func:`load_zoo`)."""
        matches = read_frame_matches(frame_matches_file(self.folder, self.tag))
        if not current_subsets(self.summary):
            matches.pop(COLLAB_ONLY, None)
        return matches

    def frames(self, subset: str = "all", iou: float = 0.5) -> list:
        return self.matches[subset][iou]

    def draws(self, subset: str = "all", iou: float = 0.5) -> tuple[float, np.ndarray]:
        """AP@``iou`` on ``subset`` and its bootstrap draws, computed once (each costs about a second)."""
        if (subset, iou) not in self._draws:
            self._draws[subset, iou] = bootstrap_draws(self.frames(subset, iou))
        return self._draws[subset, iou]


def current_subsets(summary: dict[str, Any]) -> bool:
    """Whether ``summary``'s collaboration-only subset follows today's rule
    (:data:`~revqom_plugin.opencood.metrics.VISIBILITY_SUBSETS_VERSION`: before version 2 the
    ego's own car counted as collaboration-only, before version 3 every false positive of a
    frame counted against both subsets)."""
    return summary.get("visibility_subsets_version") == VISIBILITY_SUBSETS_VERSION


def load_zoo(zoo: Path) -> dict[str, dict[str, Evaluation]]:
    """zoo model name -> evaluation tag ('' for the plain one) -> :class:`Evaluation`. An older
    evaluation's collaboration-only numbers are dropped (shown as "-"), so that no table or claim
    mixes two rules; its other numbers stand."""
    found: dict[str, dict[str, Evaluation]] = {}
    for path in sorted(Path(zoo).glob("*/eval_summary*.json")):
        tag = path.stem.removeprefix("eval_summary").lstrip("_")
        summary = json.loads(path.read_text())
        if not current_subsets(summary):
            summary = {key: value for key, value in summary.items() if COLLAB_ONLY not in key}
        found.setdefault(path.parent.name, {})[tag] = Evaluation(path.parent.name, tag, summary, path.parent)
    return found


def _interval(summary: dict[str, Any], key: str) -> str:
    """``value [low, high]``; ``-`` alone when the summary has no such value."""
    if summary.get(key) is None:
        return "-"
    low, high = summary.get(f"{key}_ci95") or (None, None)
    return f"{format_value(summary.get(key), '.3f')} [{format_value(low, '.3f')}, {format_value(high, '.3f')}]"


def main_table(zoo: dict[str, dict[str, Evaluation]], labels: dict[str, str]) -> str:
    """One row per plain evaluation (Where2comm: every threshold): bytes, AP with intervals, the visibility split."""
    lines = ["| model | bpp | bytes/agent/frame | compression | AP@0.3 | AP@0.5 [95 %] | AP@0.7 [95 %] | "
             "AP@0.5 ego-visible [95 %] | AP@0.5 collab-only [95 %] |", "|" + "---|" * 9]
    for name, evaluations in zoo.items():
        for tag, evaluation in sorted(evaluations.items()):
            s = evaluation.summary
            where2comm = s.get("codec") == "where2comm"
            if tag and not where2comm:
                continue
            ratio = s.get("compression_ratio")
            label = labels.get(name, name) + (f", threshold {s.get('comm_thre'):g}" if where2comm else "")
            lines.append(f"| {label} | {format_value(s.get('bits_per_pixel'), '.1f')} | "
                         f"{format_value(s.get('bytes_per_agent_frame'), '.0f')} | "
                         f"{'-' if ratio is None else f'{ratio:.0f}x'} | {format_value(s.get('ap30'), '.3f')} | "
                         f"{_interval(s, 'ap50')} | {_interval(s, 'ap70')} | {_interval(s, 'ap50_ego_visible')} | "
                         f"{_interval(s, 'ap50_collab_only')} |")
    return "\n".join(lines) + "\n"


def visibility_table(zoo: dict[str, dict[str, Evaluation]], labels: dict[str, str]) -> str:
    """AP@0.5 and recall@0.5 (share of the boxes a kept detection matches) per visibility
    subset, one row per plain evaluation drawn by today's subset rule; the others are counted."""
    lines = ["| model | AP@0.5 ego-visible [95 %] | recall@0.5 ego-visible | AP@0.5 collab-only [95 %] | "
             "recall@0.5 collab-only | collab-only boxes |", "|" + "---|" * 6]
    older = 0
    for name, evaluations in zoo.items():
        evaluation = evaluations.get("")
        if evaluation is None:
            continue
        s = evaluation.summary
        if not current_subsets(s) or "recall50_collab_only" not in s:
            older += 1
            continue
        lines.append(f"| {labels.get(name, name)} | {_interval(s, 'ap50_ego_visible')} | "
                     f"{format_value(s.get('recall50_ego_visible'), '.3f')} | {_interval(s, 'ap50_collab_only')} | "
                     f"{format_value(s.get('recall50_collab_only'), '.3f')} | "
                     f"{format_value(s.get('num_gt_collab_only'), '.0f')} |")
    if older:
        lines += ["", f"{older} {'model was' if older == 1 else 'models were'} last evaluated under an older subset rule "
                      f"(before `visibility_subsets_version` {VISIBILITY_SUBSETS_VERSION}) and are left out."]
    return "\n".join(lines) + "\n"


def paired(a: Evaluation, b: Evaluation, subset: str = "all", iou: float = 0.5) -> Difference:
    """AP@``iou``(a) - AP@``iou``(b) (default AP@0.5) on the same test frames, with its paired 95 % interval
    (:func:`~revqom_plugin.opencood.metrics.paired_bootstrap_difference`, each side's draws kept).

    Raises:
        ValueError: the two evaluations have different numbers of frames.
    """
    if len(a.frames(subset, iou)) != len(b.frames(subset, iou)):
        raise ValueError(f"{a.name} and {b.name} were evaluated on different numbers of frames")
    return paired_interval(a.draws(subset, iou), b.draws(subset, iou))


def _difference(value: Difference) -> str:
    return f"{value[0] * 100:+.1f} points [{value[1] * 100:+.1f}, {value[2] * 100:+.1f}]"


def plain_evaluations(zoo: dict[str, dict[str, Evaluation]]) -> dict[str, Evaluation]:
    """Each model's plain evaluation (fixed-rate coding, no threshold tag)."""
    return {name: evaluations[""] for name, evaluations in zoo.items() if "" in evaluations}


@dataclass(frozen=True)
class Recipe:
    """One fine-tuning recipe of the zoo, by model name: ReVQom-S per fine-tuning seed, the raw
    control per seed (seed i pairs with ``controls[i]``, else ``controls[0]``), no collaboration
    fine-tuned the same way (held against ``controls[0]``), and the K sweep's and the ablations'
    models (one seed, None where not trained this way), which are held against ``seeds[0]`` (the
    same seed, so the same data order). C_rr is the channel reduction ratio (C_r = C / C_rr).
    ``tries``: changes to ReVQom-S that are not in the paper, tried to close its gap to raw
    features (one seed each, held against ``seeds[0]`` like the ablations). ``k4_seeds``: K=4
    trained with every fine-tuning seed (by seed; claim (c) then pairs each with the control).
    ``seeded_settings``: role (a field above, e.g. ``"k256"``) -> that setting's models by
    fine-tuning seed, seed 0's first (its field's model); seed i is held against ``seeds[i]``."""

    seeds: Sequence[str]
    controls: Sequence[str]
    no_collaboration: str | None = None
    k4: str | None = None
    k16: str | None = None
    k256: str | None = None
    k1024: str | None = None
    alpha_099: str | None = None
    alpha_001: str | None = None
    nq2: str | None = None
    nq4: str | None = None
    crr4: str | None = None
    crr16: str | None = None
    tries: Sequence[str] = ()
    k4_seeds: Sequence[str] = ()
    seeded_settings: Mapping[str, Sequence[str]] = field(default_factory=dict)

    def k_sweep(self) -> list[str]:
        """ReVQom at K = 4, 16, 64 (``seeds[0]``), 256, 1024, those the recipe has."""
        return [n for n in (self.k4, self.k16, self.seeds[0] if self.seeds else None, self.k256, self.k1024) if n]

    def ablations(self) -> list[str]:
        """The one-setting changes from ReVQom-S the recipe has: alpha 0.99 and 0.01, n_q = 2
        and 4, C_rr = 4 and 16."""
        return [n for n in (self.alpha_099, self.alpha_001, self.nq2, self.nq4, self.crr4, self.crr16) if n]

    def setting_seeds(self, role: str) -> list[str | None]:
        """The models of setting ``role`` by fine-tuning seed: ``seeded_settings[role]``, else
        the role's one model (seed 0)."""
        return list(self.seeded_settings.get(role) or [getattr(self, role)])

    def later_seeds(self) -> list[str]:
        """The settings' models of fine-tuning seeds other than 0."""
        return [name for names in self.seeded_settings.values() for name in names[1:]]


class AlphaReading(NamedTuple):
    """One reading of claim (d): the difference in words, the reading in the row, its short name."""

    difference: str
    reading: str
    short: str


#: the claims a recipe's K sweep and ablations decide (:func:`_setting_claims`)
CLAIM_ALPHA = "(d) EMA alpha 0.8 beats 0.99"
#: claim (d)'s two readings. The paper's update weights the new value by alpha; its "standard VQ
#: (EMA = 0.99)" is VQ-VAE's decay 0.99, a weight of 0.01 on the new value
ALPHA_AS_NEW_WEIGHT = AlphaReading("alpha 0.8 - alpha 0.99", "; alpha read as the weight of the new value, as in "
                                   "the paper's update formula", "as in the formula")
ALPHA_AS_DECAY = AlphaReading("alpha 0.8 - alpha 0.01", "; 0.99 read as VQ-VAE's decay (the paper's \"standard "
                              "VQ\"), a weight of 0.01 on the new value", "as the decay of standard VQ")
CLAIM_STAGES = "(e) n_q = 3 and C_rr = 16 are the best settings"
CLAIM_K1024 = "(f) K = 1024 detects worse than K = 256"
#: how claim (e)'s C_rr is read at the zoo's C = 128: by the paper's bottleneck width C_r = 16
CRR_READING = ("; read as the paper's bottleneck width C_r = 16, which is C_rr 8 at C = 128 "
               "(C_rr 16 there: C_r 8, C_rr 4: C_r 32)")


#: what a claim's difference is: +1 above 0 beyond both the paired interval over test frames and
#: the seed spread, -1 below beyond both, 0 neither
Separation = int
#: a claim's verdict from its :data:`Separation`
VERDICTS = {1: "confirmed", -1: "refuted", 0: "not separable"}


def separation(difference: Difference, seed_spread: float) -> Separation:
    """Whether a paired AP difference (value, low, high) counts: it must exclude 0 from its
    interval and exceed ``seed_spread`` (what fine-tuning seeds alone move a model by)."""
    value, low, high = difference
    if low > 0 and value > seed_spread:
        return 1
    if high < 0 and value < -seed_spread:
        return -1
    return 0


def seed_spread(plain: dict[str, Evaluation], names: Sequence[str]) -> float:
    """The range (max - min) of AP@0.5 over the fine-tuning seeds ``names`` the zoo has (0 for one)."""
    values = [plain[n].summary["ap50"] for n in names if n in plain]
    return max(values) - min(values) if len(values) > 1 else 0.0


def claims_table(zoo: dict[str, dict[str, Evaluation]], controls: Sequence[str] = (),
                 recipes: dict[str, Recipe] | None = None) -> str:
    """The paper's six claims, each with a verdict from the zoo's paired differences (AP@0.5).

    ``controls`` names raw CoBEVT fine-tuned like the others, one per fine-tuning seed; without
    any, the reference is raw CoBEVT. Claims (b) and (c) get one row per entry of ``recipes``
    (label -> :class:`Recipe`; default: REVQOM_S_SEEDS and ``controls`` with the zoo's K=4);
    (d)-(f) one per recipe that trained their settings, where a difference counts only beyond
    both its interval and the recipe's seed spread (:func:`separation`)."""
    plain = plain_evaluations(zoo)
    rows = []
    references = [plain[name] for name in controls if name in plain]
    raw = references[0] if references else None
    raw_name = "raw CoBEVT with the same fine-tuning" if raw else "raw CoBEVT"
    raw = raw or plain.get("cobevt_raw")
    recipes = recipes or {"": Recipe(REVQOM_S_SEEDS, controls, no_collaboration="no_collaboration",
                                     k4="cobevt_revqom_k4")}
    for label, recipe in recipes.items():
        suffix = f", {label}" if label else ""
        seeds = [plain[n] for n in recipe.seeds if n in plain]
        fallback = next((plain[n] for n in recipe.controls if n in plain), raw)
        if fallback and recipe.no_collaboration in plain:
            alone = plain[recipe.no_collaboration]
            gain = paired(fallback, alone)
            verdict = VERDICTS[separation(gain, 0.0)]
            rows.append((f"(a) collaboration improves detection over the ego alone{suffix}",
                         f"{fallback.name} - {alone.name}: {_difference(gain)}; on collaboration-only "
                         f"objects {_subset_difference(fallback, alone, COLLAB_ONLY)}", verdict))
        if fallback and seeds:
            rows.append(_revqom_s_claim(seeds, [seed_reference(plain, recipe.controls, i, fallback)
                                                for i in range(len(seeds))], label))
        for names, setting in ((recipe.k4_seeds or (recipe.k4,), "K=4 (6 bpp)"), ((recipe.k16,), "K=16 (12 bpp)")):
            found = [plain[name] for name in names if name in plain]
            if fallback and found:
                rows.append(_low_rate_claim(found, [seed_reference(plain, recipe.controls, i, fallback)
                                                    for i in range(len(found))], setting, suffix))
    setting_rows = [row for label, recipe in recipes.items() for row in _setting_claims(plain, recipe, label)]
    tested = {row[0][:3] for row in setting_rows}
    for claim in (CLAIM_ALPHA, CLAIM_STAGES, CLAIM_K1024):
        if claim[:3] not in tested:
            setting_rows.append((claim, "not measured: no zoo model of these settings", "not tested"))
    rows = sorted(rows + setting_rows, key=lambda row: row[0][:3])  # by claim; recipes in their order
    lines = [f"Reference of (b) and (c): {raw_name}.", "",
             "| claim | measured (AP@0.5, paired 95 % interval over test frames) | verdict |", "|---|---|---|"]
    lines += [f"| {claim} | {numbers} | {verdict} |" for claim, numbers, verdict in rows]
    return "\n".join(lines) + "\n"


def _low_rate_claim(models: list[Evaluation], controls: list[Evaluation], setting: str,
                    suffix: str) -> tuple[str, str, str]:
    """Claim (c)'s row for one low-rate setting, its models by fine-tuning seed, seed i paired
    with ``controls[i]``: confirmed when no seed's interval reaches more than 8 points below,
    refuted when every seed's lies beyond."""
    differences = [paired(model, control) for model, control in zip(models, controls)]
    verdict = "confirmed" if all(d[1] >= -LOW_RATE_TOLERANCE for d in differences) else (
        "refuted" if all(d[2] < -LOW_RATE_TOLERANCE for d in differences) else "not separable")
    short = setting.split()[0]
    if len(differences) == 1:
        numbers = f"{short} - {controls[0].name}: {_difference(differences[0])}"
    else:
        numbers = "; ".join(f"{short} seed {i} - {control.name}: {_difference(d)}"
                            for i, (control, d) in enumerate(zip(controls, differences))) \
            + f"; {_mean_and_seed_std(differences)}"
    return f"(c) graceful at 6-12 bpp: {setting} within 8 points of raw{suffix}", numbers, verdict


def _setting_claims(plain: dict[str, Evaluation], recipe: Recipe, label: str) -> list[tuple[str, str, str]]:
    """Claims (d)-(f) for one recipe: each setting's model against ReVQom-S of the same seed, by
    fine-tuning seed where the setting has several (:meth:`Recipe.setting_seeds`). A one-seed
    difference counts beyond its interval and the recipe's seed spread (:func:`separation`);
    one over seeds when every seed's paired interval lies on the same side of 0."""
    if not recipe.seeds or recipe.seeds[0] not in plain:
        return []
    references = [plain.get(name) for name in recipe.seeds]
    spread = seed_spread(plain, recipe.seeds)
    suffix = f", {label}" if label else ""
    models = lambda role: [plain.get(name) for name in recipe.setting_seeds(role)]  # noqa: E731 - by seed

    def noise(*differences: list[tuple[int, Difference]]) -> str:
        """How the row's differences are counted: one seed's against the spread, several by seed."""
        words = []
        if any(len(d) == 1 for d in differences):
            words.append(f"seed spread of ReVQom-S {spread * 100:.1f} points" if spread
                         else "seed spread not measured (one seed)")
        if any(len(d) > 1 for d in differences):
            words.append("over seeds, each difference between models of one seed")
        return "; ".join(words)

    rows = []
    for role, reading in (("alpha_099", ALPHA_AS_NEW_WEIGHT), ("alpha_001", ALPHA_AS_DECAY)):
        difference = _seed_pairs(references, models(role))
        if difference:
            rows.append((f"{CLAIM_ALPHA}{suffix}",
                         f"{_seed_differences(reading.difference, difference)}; {noise(difference)}{reading.reading}",
                         f"{VERDICTS[_counts(difference, spread)]} ({reading.short})"))
    for setting, smaller, larger, words, reading in (
            ("n_q", "nq2", "nq4", ("n_q 3 - n_q 2", "n_q 3 - n_q 4"), ""),
            ("C_rr", "crr16", "crr4", ("C_rr 8 - C_rr 16", "C_rr 8 - C_rr 4"), CRR_READING)):
        below, above = _seed_pairs(references, models(smaller)), _seed_pairs(references, models(larger))
        if below and above:
            # ReVQom-S must beat the leaner setting and the richer one must not beat it
            beats_below, beats_above = _counts(below, spread), _counts(above, spread)
            verdict = "refuted" if -1 in (beats_below, beats_above) else (
                "confirmed" if beats_below == 1 else "not separable")
            rows.append((f"{CLAIM_STAGES}{suffix}", f"{_seed_differences(words[0], below)}; "
                         f"{_seed_differences(words[1], above)}; {noise(below, above)}{reading}",
                         f"{verdict} ({setting})"))
    difference = _seed_pairs(models("k256"), models("k1024"))
    if difference:
        rows.append((f"{CLAIM_K1024}{suffix}", f"{_seed_differences('K=256 - K=1024', difference)}; "
                     f"{noise(difference)}", VERDICTS[_counts(difference, spread)]))
    return rows


def _seed_pairs(first: Sequence[Evaluation | None], second: Sequence[Evaluation | None]) -> list[tuple[int, Difference]]:
    """(seed, ``first[seed]`` - ``second[seed]``) for each seed where the zoo has both."""
    return [(seed, paired(a, b)) for seed, (a, b) in enumerate(zip(first, second)) if a and b]


def _seed_differences(words: str, differences: list[tuple[int, Difference]]) -> str:
    """``words: difference`` for one seed, else each seed's with the mean and the seed std."""
    if len(differences) == 1:
        return f"{words}: {_difference(differences[0][1])}"
    return (f"{words}: " + "; ".join(f"seed {seed} {_difference(d)}" for seed, d in differences)
            + f"; {_mean_and_seed_std([d for _, d in differences])}")


def _counts(differences: list[tuple[int, Difference]], spread: float) -> Separation:
    """Whether a claim's difference counts: one seed's beyond its interval and ``spread``
    (:func:`separation`), several seeds' when every seed's interval lies on one side of 0."""
    if len(differences) == 1:
        return separation(differences[0][1], spread)
    return _every_seed([d for _, d in differences], 1, -1, 0)


def settings_table(zoo: dict[str, dict[str, Evaluation]], recipe: Recipe, labels: dict[str, str]) -> str:
    """The K sweep and the ablations of one recipe: bits, bytes, AP with intervals, and each
    model paired with ReVQom-S of the same seed and with the recipe's control of that seed (of
    seed 0 where the zoo has no other); a seeded setting's other seeds follow its seed 0, and
    ReVQom-S's as many seeds as any setting has."""
    plain = plain_evaluations(zoo)
    by_seed = {names[0]: names for names in recipe.seeded_settings.values()}
    if recipe.seeds and by_seed:
        by_seed[recipe.seeds[0]] = recipe.seeds[:max(len(names) for names in by_seed.values())]
    rows = [(seed, name) for first in recipe.k_sweep() + recipe.ablations()
            for seed, name in enumerate(by_seed.get(first, [first])) if name in plain]
    reference = plain.get(recipe.seeds[0]) if recipe.seeds else None
    control = next((plain[n] for n in recipe.controls if n in plain), None)
    if not rows or reference is None:
        return "No K sweep or ablation in the zoo.\n"
    lines = ["| model | bpp | bytes/agent/frame | AP@0.5 [95 %] | AP@0.7 [95 %] | - ReVQom-S (K=64, n_q=3), same seed | "
             "- control, same seed |", "|---|---|---|---|---|---|---|"]
    for seed, name in rows:
        s = plain[name].summary
        own_reference = seed_reference(plain, recipe.seeds, seed, reference)
        own_control = seed_reference(plain, recipe.controls, seed, control) if control else None
        against = "-" if name == own_reference.name else _difference(paired(plain[name], own_reference))
        lines.append(f"| {labels.get(name, name)} | {format_value(s.get('bits_per_pixel'), '.1f')} | "
                     f"{format_value(s.get('bytes_per_agent_frame'), '.0f')} | {_interval(s, 'ap50')} | "
                     f"{_interval(s, 'ap70')} | {against} | "
                     f"{_difference(paired(plain[name], own_control)) if own_control else '-'} |")
    return "\n".join(lines) + "\n"


def tries_table(zoo: dict[str, dict[str, Evaluation]], recipe: Recipe, labels: dict[str, str]) -> str:
    """The recipe's tries at closing the ReVQom-S gap: AP with intervals, each paired with
    ReVQom-S of the same seed (all objects and the visibility split) and with the control; a
    difference to ReVQom-S counts beyond its interval and the recipe's seed spread."""
    plain = plain_evaluations(zoo)
    names = [n for n in recipe.tries if n in plain]
    reference = plain.get(recipe.seeds[0]) if recipe.seeds else None
    control = next((plain[n] for n in recipe.controls if n in plain), None)
    if not names or reference is None or control is None:
        return "No try of this recipe in the zoo.\n"
    spread = seed_spread(plain, recipe.seeds)
    outcome = {1: "better", -1: "worse", 0: "not separable"}
    measured = sum(name in plain for name in recipe.seeds) > 1
    noise = (f"Seed spread of ReVQom-S (max - min over its seeds): {spread * 100:.1f} points." if measured else
             "Seed spread of ReVQom-S not measured (one seed): a difference counts beyond its interval alone.")
    lines = [noise, "",
             "| change | AP@0.5 [95 %] | AP@0.7 [95 %] | - ReVQom-S | - ReVQom-S, ego-visible cars | "
             "- ReVQom-S, collab-only cars | against ReVQom-S | - control |", "|---|---|---|---|---|---|---|---|"]
    for name in names:
        s = plain[name].summary
        against = paired(plain[name], reference)
        lines.append(f"| {labels.get(name, name)} | {_interval(s, 'ap50')} | {_interval(s, 'ap70')} | "
                     + " | ".join(_subset_differences(plain[name], reference)) + " | "
                     f"{outcome[separation(against, spread)]} | {_difference(paired(plain[name], control))} |")
    return "\n".join(lines) + "\n"


def matched_seeds_table(zoo: dict[str, dict[str, Evaluation]], changed: Sequence[str],
                        reference: Sequence[str]) -> str:
    """A change (of ReVQom-S, of the network ...) trained with each fine-tuning seed, seed i held against
    ``reference[i]`` (the same seed: the same data order) on all objects and on the visibility
    split; it is better (worse) when every seed's paired interval lies above (below) 0."""
    plain = plain_evaluations(zoo)
    pairs = [(i, plain[a], plain[b]) for i, (a, b) in enumerate(zip(changed, reference)) if a in plain and b in plain]
    if not pairs:
        return "No seed of this change in the zoo.\n"
    lines = ["| seed | AP@0.5 [95 %] | reference AP@0.5 | - reference | - reference, ego-visible cars | "
             "- reference, collab-only cars | - reference, AP@0.7 |", "|---|---|---|---|---|---|---|"]
    differences = [paired(a, b) for _, a, b in pairs]
    for seed, a, b in pairs:
        lines.append(f"| {seed} | {_interval(a.summary, 'ap50')} | {b.summary['ap50']:.3f} | "
                     + " | ".join(_subset_differences(a, b)) + f" | {_strict_difference(a, b)} |")
    outcome = _every_seed(differences, "better on every seed", "worse on every seed", "not separable on every seed")
    mean = statistics.mean(d[0] for d in differences)
    return "\n".join(lines) + (f"\n\nMean difference over {len(pairs)} seed{'s' if len(pairs) > 1 else ''}: "
                               f"{mean * 100:+.1f} points; {outcome}.\n")


def _every_seed(differences: list[Difference], above: Outcome, below: Outcome, neither: Outcome) -> Outcome:
    """``above`` when every seed's paired interval lies above 0, ``below`` when every one lies
    below 0, else ``neither``."""
    if all(d[1] > 0 for d in differences):
        return above
    return below if all(d[2] < 0 for d in differences) else neither


def _revqom_s_claim(seeds: list[Evaluation], seed_controls: list[Evaluation], label: str) -> tuple[str, str, str]:
    """Claim (b)'s row for one recipe: each seed paired with its control; confirmed when no
    seed's interval reaches below -2 points and the seed std is at most 1.5 points."""
    differences = [paired(seed, control) for seed, control in zip(seeds, seed_controls)]
    spread = statistics.stdev(d[0] for d in differences) if len(differences) > 1 else float("nan")
    within = all(d[1] >= -REVQOM_S_TOLERANCE for d in differences)  # no seed can be more than 2 points below
    worse = all(d[2] < -REVQOM_S_TOLERANCE for d in differences)
    verdict = "confirmed" if within and spread <= SEED_STD_LIMIT else ("refuted" if worse else "not separable")
    claim = "(b) ReVQom-S (18 bpp) detects as well as raw features (at most 2 points below)"
    return (f"{claim}, {label}" if label else claim,
            "; ".join(f"seed {i} - {control.name}: {_difference(d)}"
                      for i, (control, d) in enumerate(zip(seed_controls, differences)))
            + f"; {_mean_and_seed_std(differences)}", verdict)


def _mean_and_seed_std(differences: list[Difference]) -> str:
    """The mean of paired differences (one per fine-tuning seed) and their standard deviation, in points."""
    mean = statistics.mean(d[0] for d in differences)
    std = (f"{statistics.stdev(d[0] for d in differences) * 100:.1f} points" if len(differences) > 1
           else "not measured (one seed)")
    return f"mean {mean * 100:+.1f} points, seed std {std}"


def seed_reference(plain: dict[str, Evaluation], controls: Sequence[str], seed: int,
                   fallback: Evaluation) -> Evaluation:
    """The control of fine-tuning seed ``seed`` when the zoo has it, else ``fallback``."""
    return plain.get(controls[seed]) if seed < len(controls) and controls[seed] in plain else fallback


def seed_table(zoo: dict[str, dict[str, Evaluation]], families: dict[str, Sequence[str]]) -> str:
    """Per family of fine-tuning seeds (label -> model names by seed): each seed's AP@0.5,
    the mean and the standard deviation over seeds, and the means on the visibility split."""
    plain = plain_evaluations(zoo)
    lines = ["| family | AP@0.5 per seed | mean | seed std | ego-visible mean | collab-only mean |",
             "|---|---|---|---|---|---|"]
    for label, names in families.items():
        found = [plain[n].summary for n in names if n in plain]
        if not found:
            continue
        values = [s["ap50"] for s in found]
        spread = f"{100 * statistics.stdev(values):.1f} points" if len(values) > 1 else "-"
        lines.append(f"| {label} | {' / '.join(f'{v:.3f}' for v in values)} | {statistics.mean(values):.3f} | "
                     f"{spread} | {_mean_of(found, 'ap50_ego_visible')} | {_mean_of(found, 'ap50_collab_only')} |")
    return "\n".join(lines) + "\n"


def _strict_difference(a: Evaluation, b: Evaluation, iou: float = 0.7) -> str:
    """AP@``iou`` of ``a`` minus ``b``, paired; "-" unless both match records hold that IoU."""
    return _difference(paired(a, b, iou=iou)) if iou in a.matches["all"] and iou in b.matches["all"] else "-"


def _mean_of(summaries: list[dict[str, Any]], key: str) -> str:
    """The mean of ``key`` over every summary; "-" unless every summary has it."""
    values = [s.get(key) for s in summaries]
    return "-" if None in values or not values else f"{statistics.mean(values):.3f}"


def _subset_difference(a: Evaluation, b: Evaluation, subset: str) -> str:
    """a - b paired on ``subset``, formatted ("-" where either evaluation lacks the subset)."""
    return _difference(paired(a, b, subset)) if subset in a.matches and subset in b.matches else "-"


def _subset_differences(a: Evaluation, b: Evaluation) -> list[str]:
    """a - b paired on all objects, the ego-visible and the collaboration-only ones."""
    return [_subset_difference(a, b, subset) for subset in ("all", "ego_visible", COLLAB_ONLY)]


def control_differences(zoo: dict[str, dict[str, Evaluation]], controls: Sequence[str],
                        references: dict[str, str] | None = None) -> str:
    """Every other model's plain evaluation minus its control, paired, on all objects and on
    each visibility subset. A model's control is ``references[name]`` where that names a model
    of the zoo (one fine-tuned as long, say), else the control of its own fine-tuning seed when
    its name ends in ``_seed<i>`` and the zoo has that control, else ``controls[0]``."""
    plain = plain_evaluations(zoo)
    if not controls or controls[0] not in plain:
        return "No control in the zoo.\n"
    references = references or {}
    lines = ["| model - its control | control | AP@0.5 | ego-visible | collab-only |", "|---|---|---|---|---|"]
    for name, evaluation in plain.items():
        if name in controls:
            continue
        stem, _, seed = name.rpartition("_seed")
        if references.get(name) in plain:
            reference = plain[references[name]]
        elif stem and seed.isdigit():
            reference = seed_reference(plain, controls, int(seed), plain[controls[0]])
        else:
            reference = plain[controls[0]]
        lines.append(f"| {name} | {reference.name} | " + " | ".join(_subset_differences(evaluation, reference)) + " |")
    return "\n".join(lines) + "\n"


def bypass_table(zoo: dict[str, dict[str, Evaluation]], references: dict[str, str] | None = None,
                 tag: str = BYPASS_TAG) -> str:
    """Each model evaluated with raw features through its codec (``tag``: :data:`BYPASS_TAG`, every
    map; :data:`RAW_MESSAGES_TAG`, the collaborators' only) against itself with its codec and
    against its control (``references``), paired, on all objects and each visibility subset:
    does the model lose in the messages or in what fine-tuning made of the rest?"""
    plain = plain_evaluations(zoo)
    references = references or {}
    lines = ["| model | control | subset | AP@0.5 with codec | with raw features | raw - with codec | "
             "with codec - control | raw - control |", "|" + "---|" * 8]
    for name, evaluations in zoo.items():
        bypassed, coded = evaluations.get(tag), plain.get(name)
        control = plain.get(references.get(name, ""))
        if bypassed is None or coded is None or control is None:
            continue
        for subset in ("all", "ego_visible", COLLAB_ONLY):
            key = "ap50" if subset == "all" else f"ap50_{subset}"
            cells = [name, control.name, subset, format_value(coded.summary.get(key), ".3f"),
                     format_value(bypassed.summary.get(key), ".3f"), _subset_difference(bypassed, coded, subset),
                     _subset_difference(coded, control, subset), _subset_difference(bypassed, control, subset)]
            lines.append("| " + " | ".join(cells) + " |")
    if len(lines) == 2:
        return f"No model evaluated with raw features ({tag}) and its control in the zoo.\n"
    return "\n".join(lines) + "\n"


def own_ego_comparison(zoo: dict[str, dict[str, Evaluation]], controls: Sequence[str]) -> str:
    """Where ReVQom-S loses: per seed, the own-ego variant (the ego fuses its raw map, only the
    collaborators' maps are quantized) against ReVQom-S and against the control, paired."""
    plain = plain_evaluations(zoo)
    lines = ["| seed | own ego - ReVQom-S | own ego - control | ReVQom-S - control | "
             "own ego - ReVQom-S, collab-only |", "|---|---|---|---|---|"]
    for seed, (own, revqom) in enumerate(zip(OWN_EGO_SEEDS, REVQOM_S_SEEDS)):
        control = controls[seed] if seed < len(controls) else None
        if own not in plain or revqom not in plain or control not in plain:
            continue
        a, b, c = plain[own], plain[revqom], plain[control]
        lines.append(f"| {seed} | {_difference(paired(a, b))} | {_difference(paired(a, c))} | "
                     f"{_difference(paired(b, c))} | {_subset_difference(a, b, COLLAB_ONLY)} |")
    if len(lines) == 2:
        return "No own-ego ReVQom-S with its ReVQom-S and control seeds in the zoo.\n"
    return "\n".join(lines) + "\n"


def where2comm_comparison(zoo: dict[str, dict[str, Evaluation]],
                          recipes: dict[str, Sequence[str]] | None = None, curve_model: str = "where2comm",
                          reference: str | None = None) -> str:
    """The Where2comm model ``curve_model``'s curve (each threshold's bytes and AP@0.5; with
    ``reference``, a raw-feature model trained as long, each point minus it, paired) and, per
    ReVQom-S recipe (label -> model names by seed; default REVQOM_S_SEEDS), each seed against
    its best point (bytes ratio, paired AP@0.5 difference, the verdict on "at or above
    Where2comm's best AP with <= 1/10 of its bytes") and against its best point that sends at
    most ReVQom-S's bytes (the verdict on "above it at equal bytes")."""
    curve = sorted((e for e in zoo.get(curve_model, {}).values() if e.summary.get("codec") == "where2comm"),
                   key=lambda e: e.summary.get("bytes_per_agent_frame") or 0.0)
    found = {label: [zoo[n][""] for n in names if "" in zoo.get(n, {})]
             for label, names in (recipes or {"": REVQOM_S_SEEDS}).items()}
    found = {label: seeds for label, seeds in found.items() if seeds}
    if not curve or not found:
        return f"No Where2comm curve ({curve_model}) or no ReVQom-S model in the zoo.\n"
    baseline = zoo.get(reference or "", {}).get("")
    revqom_bytes = next(iter(found.values()))[0].summary["bytes_per_agent_frame"]
    lines = ["| Where2comm threshold | its bytes/agent/frame | its AP@0.5 [95 %] | ReVQom-S bytes / its bytes |"
             + (f" its AP@0.5 - {reference} |" if baseline else ""), "|---|---|---|---|" + ("---|" if baseline else "")]
    for point in curve:
        s = point.summary
        ratio = f"{revqom_bytes / s['bytes_per_agent_frame']:.4f}" if s.get("bytes_per_agent_frame") else "-"
        lines.append(f"| {s.get('comm_thre'):g} | {format_value(s.get('bytes_per_agent_frame'), '.0f')} | "
                     f"{_interval(s, 'ap50')} | {ratio} |" + (f" {_difference(paired(point, baseline))} |"
                                                             if baseline else ""))
    best = max(curve, key=lambda e: e.summary.get("ap50") or 0.0)
    best_bytes = best.summary.get("bytes_per_agent_frame") or 0.0
    lines += ["", f"Where2comm's best AP@0.5 is {_point(best)}."]
    for label, seeds in found.items():
        share = seeds[0].summary["bytes_per_agent_frame"] / best_bytes if best_bytes else float("inf")
        differences = [paired(seed, best) for seed in seeds]  # against the best point only (each costs seconds)
        lines += ["", f"ReVQom-S{f', {label},' if label else ''} minus that point: {_by_seed(differences)}"
                  + f". With {share:.4f} of its bytes: {_where2comm_verdict(differences, share, best_bytes)}."]
        cheap = best_within(curve, seeds[0].summary["bytes_per_agent_frame"])
        if cheap is not None:
            differences = [paired(seed, cheap) for seed in seeds]
            lines += ["", f"At equal bytes (at most ReVQom-S's {seeds[0].summary['bytes_per_agent_frame']:.0f}) "
                          f"Where2comm's best is {_point(cheap)}; ReVQom-S minus it: {_by_seed(differences)}: "
                          f"{_side_verdict(differences)}."]
    return "\n".join(lines) + "\n"


def best_within(curve: Sequence[Evaluation], max_bytes: float) -> Evaluation | None:
    """The point of a Where2comm ``curve`` with the best AP@0.5 among those sending at most
    ``max_bytes`` per agent and frame (equal bytes); None if every point sends more."""
    within = [e for e in curve if (e.summary.get("bytes_per_agent_frame") or 0.0) <= max_bytes]
    return max(within, key=lambda e: e.summary.get("ap50") or 0.0) if within else None


def _point(evaluation: Evaluation) -> str:
    """A Where2comm point: its AP@0.5, threshold and bytes per agent and frame."""
    s = evaluation.summary
    return (f"{format_value(s.get('ap50'), '.3f')} at threshold {s.get('comm_thre'):g} "
            f"({format_value(s.get('bytes_per_agent_frame') or 0.0, '.0f')} bytes)")


def _by_seed(differences: list[Difference]) -> str:
    return "; ".join(f"seed {i}: {_difference(d)}" for i, d in enumerate(differences))


def _where2comm_verdict(differences: list[Difference], share: float, best_bytes: float) -> str:
    if not best_bytes:
        return "missed: Where2comm's best point sends nothing"
    if share > WHERE2COMM_BYTES_SHARE:
        return f"missed: ReVQom-S sends {share:.2f} of the bytes of Where2comm's best point"
    return _side_verdict(differences)


def _side_verdict(differences: list[Difference]) -> str:
    """Whether every seed's paired difference is above 0 (its whole interval), within the
    2-point tolerance, below 0, or none of these."""
    if all(d[1] > 0 for d in differences):
        return "met: every seed above it, beyond the interval"
    if all(d[1] >= -REVQOM_S_TOLERANCE for d in differences):
        return "met within the 2-point tolerance"
    if all(d[2] < 0 for d in differences):
        return "missed: every seed below it, beyond the interval"
    return "not separable"


#: the lossless codings of the entropy table: evaluation tag -> how the table names it
ENTROPY_CODING_NAMES = {"": "fixed rate", "entropy": "order-0 ANS", "context": "context ANS"}


def entropy_table(zoo: dict[str, dict[str, Evaluation]]) -> str:
    """Each entropy-coded model at the fixed rate and with every lossless coding it was measured
    with (:data:`ENTROPY_CODING_NAMES`), with each stage's most frequent code's share."""
    lines = ["| model | coding | bytes/agent/frame | bpp (with header) | index entropy bpp | "
             "top code share per stage | AP@0.5 |", "|---|---|---|---|---|---|---|"]
    coded = [tag for tag in ENTROPY_CODING_NAMES if tag]
    for name, evaluations in zoo.items():
        if not any(tag in evaluations for tag in coded):
            continue
        for tag, coding in ENTROPY_CODING_NAMES.items():
            if tag not in evaluations:
                continue
            s = evaluations[tag].summary
            shares = ", ".join(f"{100 * v:.0f} %" for v in s.get("top_code_share_per_stage", []))
            lines.append(f"| {name} | {coding} | {format_value(s.get('bytes_per_agent_frame'), '.0f')} | "
                         f"{format_value(s.get('bits_per_pixel'), '.2f')} | "
                         f"{format_value(s.get('index_entropy_bits_per_pixel'), '.2f')} | {shares or '-'} | "
                         f"{format_value(s.get('ap50'), '.3f')} |")
    if len(lines) == 2:
        return "No entropy-coded evaluation in the zoo.\n"
    return "\n".join(lines) + "\n"


def learned_coding_table(zoo_dir: Path) -> str:
    """Each zoo model's ``learned_coding.json`` (``revqom-learned-coding``): bytes a map and bits
    per pixel (95 % interval over test frames) of the fixed rate, the shipped tables (also
    fitted on the network's training frames) and the learned context model, the learned model's stage prefixes and ideal bits per stage."""
    paths = sorted(Path(zoo_dir).glob("*/learned_coding.json"))
    if not paths:
        return "No learned-coding measurement in the zoo.\n"
    lines = ["| model | fixed | order-0 ANS | context ANS | context ANS, the network's frames | learned | "
             "learned, stage 0 | learned, stages 0-1 | learned ideal bits per stage | train maps, steps, window, minutes | "
             "encode / decode ms |", "|" + "---|" * 11]

    def cell(rate: dict[str, Any] | None) -> str:
        if rate is None:
            return "-"
        low, high = rate["bits_per_pixel_interval"]
        return f"{rate['bytes_per_map']:.0f} B, {rate['bits_per_pixel']:.2f} [{low:.2f}, {high:.2f}]"

    for path in paths:
        summary = json.loads(path.read_text())
        rates, network = summary["rates"], summary["network"]
        per_stage = ", ".join(f"{bits:.2f}" for bits in network["ideal_bits_per_pixel_per_stage"])
        lines.append(f"| {path.parent.name} | {cell(rates.get('fixed'))} | {cell(rates.get('order0'))} | "
                     f"{cell(rates.get('context'))} | {cell(rates.get('context_matched'))} | {cell(rates.get('network'))} | "
                     f"{cell(rates.get('network_stages1'))} | {cell(rates.get('network_stages2'))} | {per_stage} | "
                     f"{network.get('train_maps', '-')}, {network.get('steps_per_stage', '-')}, "
                     f"{'x'.join(str(n) for n in network.get('above_window', (2, 5)))}, "
                     f"{format_value(network.get('train_seconds', float('nan')) / 60, '.0f')} | "
                     f"{summary['encode_ms_per_map']:.0f} / {summary['decode_ms_per_map']:.0f} |")
    return "\n".join(lines) + "\n"


def _link_of(summary: dict[str, Any]) -> dict[str, Any]:
    return summary.get("link") or {}


def sends_less(summary: dict[str, Any]) -> bool:
    """Whether the evaluation's link sends less than the whole map: a byte budget or a stage prefix."""
    link = _link_of(summary)
    return link.get("max_bytes") is not None or link.get("num_stages") is not None


def on_budget_curve(summary: dict[str, Any], curve_link: Mapping[str, Any]) -> bool:
    """Whether the evaluation is a point of its model's budget curve: a byte budget whose link has
    ``curve_link``'s fields (say its fill and priority) and something sent."""
    link = _link_of(summary)
    return link.get("max_bytes") is not None and all(link.get(k) == v for k, v in curve_link.items()) \
        and bool(summary.get("bytes_per_agent_frame"))


def _packing_words(link: Mapping[str, Any]) -> str:
    """``", context-coded in bundles of <= 1400 B"`` and the like: how a link's codes are coded
    and packed, empty for fixed-rate codes in one packet per tile."""
    coded = "" if link.get("coding") in (None, "fixed") else f", {link['coding']}-coded"
    return coded + ("" if link.get("bundle_bytes") is None else f" in bundles of <= {link['bundle_bytes']} B")


def what_is_sent(summary: dict[str, Any]) -> str:
    """The link of an evaluation in words: the whole map, a stage prefix, or a budget and how it is spent."""
    link = _link_of(summary)
    if link.get("max_bytes") is not None:
        coded = "" if link.get("coding") in (None, "fixed") else f", {link['coding']}-coded"
        if link.get("fill") == "map":
            bundles = "" if link.get("bundle_bytes") is None else f" in bundles of <= {link['bundle_bytes']} B"
            return f"{link['max_bytes']} B budget{coded}: the largest whole-map stage prefix in one message, else " \
                f"{link.get('tile_size')}x{link.get('tile_size')} tiles{bundles}, stage 0 of every tile first"
        fill = "whole tiles in turn" if link.get("fill") == "tiles" else "stage 0 of every tile first"
        order = "by feature content" if link.get("priority") == "features" else "by non-background codes"
        return f"{link['max_bytes']} B budget, {link.get('tile_size')}x{link.get('tile_size')} tiles" \
            f"{_packing_words(link)}, {fill}, {order}"
    if link.get("num_stages") is not None:
        return f"whole map, stages 1-{link['num_stages']} of {summary.get('n_q')}{_packing_words(link)}"
    return "whole map, every stage"


def budget_table(zoo: dict[str, dict[str, Evaluation]], curve_model: str | None = None) -> str:
    """Each model evaluated with less than its whole map sent (a byte budget per collaborator
    and frame, the unsent pixels taking the ego's features; or a stage prefix), against
    itself with the whole map, paired, on all objects and on the collaboration-only cars;
    with ``curve_model`` (a Where2comm model), each row also against that curve's best point
    that sends at most the row's bytes (equal bytes), paired."""
    curve = [e for e in zoo.get(curve_model or "", {}).values() if e.summary.get("codec") == "where2comm"]
    lines = ["| model | what each collaborator sends | bytes/agent/frame | bpp | pixels arrived | AP@0.5 [95 %] | "
             "AP@0.7 | AP@0.5 collab-only | - whole map | - whole map, collab-only |"
             + (" Where2comm's best at <= these bytes | - it |" if curve else ""), "|" + "---|" * (12 if curve else 10)]
    for name, evaluations in zoo.items():
        whole = evaluations.get("")
        less = [e for tag, e in evaluations.items() if tag and sends_less(e.summary)]
        if whole is None or not less:
            continue
        for evaluation in [whole, *sorted(less, key=lambda e: -e.summary.get("bytes_per_agent_frame", 0))]:
            s = evaluation.summary
            sent = s.get("bytes_per_agent_frame") or 0.0
            arrived = s.get("arrived_pixel_fraction", 1.0)
            cells = [name, what_is_sent(s), format_value(sent, ".0f"), format_value(s.get("bits_per_pixel"), ".2f"),
                     f"{100 * arrived:.0f} %", _interval(s, "ap50"), format_value(s.get("ap70"), ".3f"),
                     format_value(s.get("ap50_collab_only"), ".3f")]
            cells += ["", ""] if evaluation is whole else \
                [_difference(paired(evaluation, whole)), _subset_difference(evaluation, whole, COLLAB_ONLY)]
            if curve:
                cheap = best_within(curve, sent)
                cells += [_point(cheap), _difference(paired(evaluation, cheap))] if cheap else ["-", "-"]
            lines.append("| " + " | ".join(cells) + " |")
    if len(lines) == 2:
        return "No model evaluated under a byte budget or a stage prefix in the zoo.\n"
    return "\n".join(lines) + "\n"


def budget_seeds_table(zoo: dict[str, dict[str, Evaluation]], seeds: Sequence[str],
                       against: Sequence[tuple[str, str]] = ()) -> str:
    """One recipe's links that send less than the whole map, over its fine-tuning seeds
    (``seeds[i]`` is seed i): each tag that every seed was evaluated with, its mean bytes and
    AP@0.5 and each seed's paired difference to that seed's whole map, with their mean and seed
    std; then each pair ``(a, b)`` of ``against``, tag a held against tag b seed by seed (paired,
    the same model), at AP@0.5 and AP@0.7."""
    found = [zoo[name] for name in seeds if "" in zoo.get(name, {})]
    if len(found) < 2:
        return "Fewer than two seeds of this recipe were evaluated with less than the whole map.\n"
    tags = [tag for tag, e in found[0].items() if tag and sends_less(e.summary) and all(tag in f for f in found)]
    tags.sort(key=lambda tag: -(found[0][tag].summary.get("bytes_per_agent_frame") or 0.0))
    lines = ["| what each collaborator sends | seeds | bytes/agent/frame, mean | AP@0.5, mean +- seed std | "
             "- whole map, by seed | - whole map, over seeds |", "|---|---|---|---|---|---|"]
    for tag in tags:
        evaluations = [f[tag] for f in found]
        differences = [paired(f[tag], f[""]) for f in found]
        ap50 = [e.summary["ap50"] for e in evaluations]
        sent = statistics.mean(e.summary.get("bytes_per_agent_frame") or 0.0 for e in evaluations)
        lines.append(f"| {what_is_sent(evaluations[0].summary)} | {len(found)} | {sent:.0f} | "
                     f"{statistics.mean(ap50):.3f} +- {statistics.stdev(ap50):.3f} | {_by_seed(differences)} | "
                     f"{_mean_and_seed_std(differences)} |")
    for a, b in against:
        pairs = [(f[a], f[b]) for f in found if a in f and b in f]
        if len(pairs) < 2:
            continue
        lines += ["", f"{what_is_sent(pairs[0][0].summary)} against {what_is_sent(pairs[0][1].summary)}, "
                      f"seed by seed:", "", "| IoU | by seed | over seeds | outcome |", "|---|---|---|---|"]
        for iou in (0.5, 0.7):
            differences = [paired(x, y, iou=iou) for x, y in pairs]
            outcome = _every_seed(differences, "higher on every seed", "lower on every seed", "not separable")
            lines.append(f"| {iou:g} | {_by_seed(differences)} | {_mean_and_seed_std(differences)} | {outcome} |")
    return "\n".join(lines) + "\n"


def score_threshold_line(zoo: dict[str, dict[str, Evaluation]]) -> str:
    """Which post-processing confidence threshold the evaluations used, naming any that differ."""
    used: dict[Any, list[str]] = {}
    for name, evaluations in zoo.items():
        for tag, evaluation in evaluations.items():
            used.setdefault(evaluation.summary.get("score_threshold"), []).append(f"{name} {tag}".strip())
    if len(used) == 1:
        return f"Every evaluation keeps the boxes above confidence {format_value(next(iter(used)), 'g')}."
    parts = [f"{format_value(threshold, 'g')}: {', '.join(names)}" for threshold, names in used.items()]
    return "**The evaluations used different confidence thresholds** (" + "; ".join(parts) + ")."


def seed_family_points(zoo: dict[str, dict[str, Evaluation]], families: dict[str, Sequence[str]]) -> list[dict]:
    """One rate-accuracy point per family of fine-tuning seeds: the mean over the seeds' plain
    evaluations (:func:`mean_point`), as a family of its own."""
    plain = plain_evaluations(zoo)
    found = {label: [plain[n].summary for n in names if n in plain] for label, names in families.items()}
    return [mean_point(summaries, label) for label, summaries in found.items() if summaries]


def mean_point(summaries: Sequence[dict[str, Any]], family: str) -> dict[str, Any]:
    """One rate-accuracy point for the evaluations of one thing over fine-tuning seeds: the
    mean AP (``ap50``, ``ap70``) with the standard deviation (``ap50_std``, ``ap70_std``; None
    for one seed), at the first's bytes and link, as ``family``."""
    point = {**summaries[0], "family": family,
             "method": f"{family}, mean of {len(summaries)} seed{'s' if len(summaries) > 1 else ''}"
                       + (" +- 1 std" if len(summaries) > 1 else "")}
    for key in ("ap50", "ap70"):
        values = [s[key] for s in summaries if s.get(key) is not None]
        if values:
            point[key] = statistics.mean(values)
            point[f"{key}_std"] = statistics.stdev(values) if len(values) > 1 else None
    return point


def _curve_points(zoo: dict[str, dict[str, Evaluation]], names: Sequence[str], family: str,
                  on_curve: Callable[[dict[str, Any]], bool], top: str | None) -> list[dict[str, Any]]:
    """A curve of one model or of a family of fine-tuning seeds (``names``): its evaluation
    ``top`` (None: none) and each evaluation ``on_curve`` accepts, each the mean over the seeds
    evaluated with every one of them (:func:`mean_point`), by bytes from the most; [] where
    no seed has one."""
    tags_of = {name: {tag for tag, e in zoo[name].items() if on_curve(e.summary)}
               for name in names if "" in zoo.get(name, {})}
    seeds = [name for name, tags in tags_of.items() if tags]
    if not seeds:
        return []
    tags = sorted(set.intersection(*(tags_of[name] for name in seeds)),
                  key=lambda tag: -(zoo[seeds[0]][tag].summary.get("bytes_per_agent_frame") or 0.0))
    return [mean_point([zoo[name][tag].summary for name in seeds], family)
            for tag in ((top, *tags) if top is not None else tags)]


def budget_curve_points(zoo: dict[str, dict[str, Evaluation]], names: Sequence[str], label: str,
                        curve_link: Mapping[str, Any]) -> list[dict[str, Any]]:
    """The budget curve of one model, or of a family of fine-tuning seeds (``names``): its whole
    map and each budget with ``curve_link``'s fields (:func:`on_budget_curve`), over the seeds
    as :func:`_curve_points`, named ``"<label>, under a byte budget"``, the map fill's words
    and how the curve link codes and packs the tiles."""
    prefixes = ", the largest whole-map prefix first" if curve_link.get("fill") == "map" else ""
    return _curve_points(zoo, names, f"{label}, under a byte budget{prefixes}{_packing_words(curve_link)}",
                         lambda summary: on_budget_curve(summary, curve_link), "")


def is_coded_whole_map(summary: dict[str, Any], coding: str) -> bool:
    """Whether the evaluation sends whole-map messages coded with ``coding`` (every stage or a
    stage prefix; no budget, no loss)."""
    link = _link_of(summary)
    return link.get("coding") == coding and link.get("max_bytes") is None and not link.get("tile_loss")


def prefix_curve_points(zoo: dict[str, dict[str, Evaluation]], names: Sequence[str], label: str,
                        coding: str) -> list[dict[str, Any]]:
    """The stage-prefix curve of one model or family (``names``): its whole maps coded with
    ``coding``, every stage and each stage prefix (:func:`is_coded_whole_map`), over the seeds
    as :func:`_curve_points`, named ``"<label>, <coding>-coded stage prefixes"``."""
    return _curve_points(zoo, names, f"{label}, {coding}-coded stage prefixes",
                         lambda summary: is_coded_whole_map(summary, coding), None)


def plot_points(zoo: dict[str, dict[str, Evaluation]], labels: dict[str, str], families: dict[str, Sequence[str]],
                recipes: dict[str, Recipe],
                curves_of_models: dict[str, Sequence[str]] | None = None,
                left_off: Sequence[str] = (),
                budget_curve_links: Sequence[Mapping[str, Any]] = (),
                prefix_curve_coding: str | None = None) -> list[dict[str, Any]]:
    """The rate-accuracy plot's points: each seed family as its mean (:func:`seed_family_points`),
    each recipe's K sweep as one curve, and every other evaluation but the entropy-coded ones
    and the ablations. A ReVQom model outside a family or a sweep is a point of its own (two
    such models come from different recipes); ``curves_of_models`` (label -> model names) joins other
    models of one recipe into a curve of their own (a Where2comm model's with all its thresholds);
    the other Where2comm thresholds, the other autoencoders' N and the single raw-feature models
    are joined by codec. A model's budget evaluations with the fields of one of
    ``budget_curve_links`` and its whole map are a curve of their own, one a link
    (:func:`budget_curve_points`; none without links), over the seeds of its family where it has one (a try's too); its
    other evaluations that send less (another budget's fill, priority or tile size, a stage
    prefix) are left out, as are the settings' later seeds (the sweep is seed 0's) and the
    models named in ``left_off`` (superseded ones). With ``prefix_curve_coding``, a model's
    whole maps coded that way (every stage and each stage prefix) are one more curve
    (:func:`prefix_curve_points`)."""
    points = seed_family_points(zoo, families)
    in_families = {name for names in families.values() for name in names}
    curves = {name: f"ReVQom K sweep, {label}" for label, recipe in recipes.items()
              if len(recipe.k_sweep()) > 2 for name in recipe.k_sweep()}
    curves.update({name: label for label, names in (curves_of_models or {}).items() for name in names})
    unplotted = {name for recipe in recipes.values()
                 for name in (*recipe.ablations(), *recipe.tries, *recipe.later_seeds())} | set(left_off)
    budget_curves: list[dict[str, Any]] = []  # drawn last, so that they take the last colours and leave the others'
    family_of = {name: label for label, names in families.items() for name in names}
    curved: set[str] = set()  # families and models whose budget curve is drawn
    for name, evaluations in zoo.items():
        label = labels.get(name, name)
        family_label = family_of.get(name, label)
        if name not in left_off and family_label not in curved:
            seeds = families[family_of[name]] if name in family_of else [name]
            found = [*(point for link in budget_curve_links
                       for point in budget_curve_points(zoo, seeds, family_label, link)),
                     *(prefix_curve_points(zoo, seeds, family_label, prefix_curve_coding) if prefix_curve_coding
                       else ())]
            if found:
                curved.add(family_label)
                budget_curves += found
        for tag, evaluation in evaluations.items():
            if tag in UNPLOTTED_TAGS or name in unplotted or (name in in_families and not tag and name not in curves) \
                    or sends_less(evaluation.summary):
                continue
            if name in curves and (not tag or evaluation.summary.get("codec") == "where2comm"):
                family = {"family": curves[name], "method": curves[name]}
            else:
                family = {"family": label} if evaluation.summary.get("codec") == "revqom" else {}
            points.append({**evaluation.summary, "method": label, **family})
    return points + budget_curves


def write_report(zoo_dir: Path, out: Path, labels: dict[str, str], controls: Sequence[str] = (),
                 families: dict[str, Sequence[str]] | None = None, references: dict[str, str] | None = None,
                 recipes: dict[str, Recipe] | None = None,
                 matched: dict[str, tuple[Sequence[str], Sequence[str]]] | None = None,
                 curves_of_models: dict[str, Sequence[str]] | None = None,
                 where2comm_curves: dict[str, tuple[str, str | None]] | None = None,
                 left_off_plot: Sequence[str] = (), budget_curve: str | None = None,
                 budget_curve_links: Sequence[Mapping[str, Any]] = (),
                 budget_seeds: dict[str, tuple[Sequence[str], Sequence[tuple[str, str]]]] | None = None,
                 prefix_curve_coding: str | None = None) -> Path:
    """``OUT/zoo_results.md`` and ``OUT/rate_accuracy.png`` from the published zoo, the models
    in the order of ``labels`` (name -> row label); ``controls`` and ``recipes`` as in
    :func:`claims_table` (each recipe is also held against Where2comm), ``families`` as in
    :func:`seed_table`, ``references`` as in :func:`control_differences`, ``matched`` (label ->
    the change's models by seed, the reference's by seed) as in :func:`matched_seeds_table`,
    ``curves_of_models`` as in :func:`plot_points`, ``where2comm_curves`` (label -> the Where2comm
    model and its raw-feature reference or None; default release 3's ``where2comm``) as in
    :func:`where2comm_comparison`, ``left_off_plot`` as ``left_off`` of :func:`plot_points`,
    ``budget_curve`` as ``curve_model`` of :func:`budget_table`, ``budget_curve_links`` and
    ``prefix_curve_coding`` as in :func:`plot_points`, ``budget_seeds`` (label -> a recipe's models by seed and the tags to hold
    against each other) as in :func:`budget_seeds_table`. A recipe's K sweep
    is one curve of the plot and gets a table with its ablations (which the plot leaves out)."""
    position = {name: i for i, name in enumerate(labels)}
    zoo = dict(sorted(load_zoo(zoo_dir).items(), key=lambda item: position.get(item[0], len(position))))
    out.mkdir(parents=True, exist_ok=True)
    rate_accuracy_plot(plot_points(zoo, labels, families or {}, recipes or {}, curves_of_models, left_off_plot,
                                   budget_curve_links, prefix_curve_coding),
                       out / "rate_accuracy.png",
                       title="Synthetic zoo benchmark, 300 test frames")
    text = ["# The zoo on the synthetic benchmark (test split)", "", score_threshold_line(zoo), "",
            main_table(zoo, labels),
            "## Ego-visible and collaboration-only cars", "", visibility_table(zoo, labels),
            "## Paired differences to the control", "", control_differences(zoo, controls, references),
            "## Fine-tuning seeds", "", seed_table(zoo, families or {}),
            "## The paper's claims", "", claims_table(zoo, controls, recipes),
            *(line for label, recipe in (recipes or {}).items() if len(recipe.k_sweep()) > 2 or recipe.ablations()
              for line in (f"## The K sweep and the ablations, {label}", "", settings_table(zoo, recipe, labels))),
            *(line for label, recipe in (recipes or {}).items() if recipe.tries
              for line in (f"## Tries at closing the ReVQom-S gap, {label}", "", tries_table(zoo, recipe, labels))),
            *(line for label, (changed, reference) in (matched or {}).items()
              for line in (f"## {label}, seed by seed", "", matched_seeds_table(zoo, changed, reference))),
            "## Where ReVQom-S loses: the ego's own map", "", own_ego_comparison(zoo, controls),
            "## Where the codec models lose: the codec bypassed", "", bypass_table(zoo, references),
            "## Where the codec models lose: the collaborators' maps raw", "",
            bypass_table(zoo, references, RAW_MESSAGES_TAG),
            *(line for label, (model, reference) in (where2comm_curves or {"": ("where2comm", None)}).items()
              for line in (f"## ReVQom-S against Where2comm's curve{f', {label}' if label else ''}", "",
                           where2comm_comparison(zoo, {name: recipe.seeds for name, recipe in recipes.items()}
                                                 if recipes else None, model, reference))),
            "## Less than the whole map: a byte budget or a stage prefix", "", budget_table(zoo, budget_curve),
            *(line for label, (seeds, against) in (budget_seeds or {}).items()
              for line in (f"## Byte budgets over seeds, {label}", "", budget_seeds_table(zoo, seeds, against))),
            "## Entropy coding", "", entropy_table(zoo),
            "## The learned context model", "", learned_coding_table(zoo_dir)]
    path = out / "zoo_results.md"
    path.write_text("\n".join(text))
    return path
