"""`revqom-demo`: the zoo's baselines and the paper's step, ReVQom-S fine-tuned from raw CoBEVT.

    revqom-demo [--quick] [--out results/demo] [--zoo zoo] [--data DIR] [--steps N] [--max_frames N]

Steps (each one skipped when its output is already there, so an interrupted run resumes):

1. data: the zoo's test split (300 frames) and a tenth of its training split (200
   frames, the first 10 scenes), generated into ``data/synthetic_zoo_demo`` (the scenes
   are the zoo data's own: a scene's seed depends on its split and index only); with
   ``--data`` an existing zoo data folder (``revqom-make-data --preset zoo``) instead;
2. the baselines of the paper's step (:data:`BASELINES`): the zoo's raw CoBEVT (its
   fine-tunes' base, :data:`~.zoo.FINE_TUNE_BASE`), its control (the same 100-step
   fine-tuning with raw features), no collaboration and the zoo's ReVQom-S, copied from
   ``--zoo`` into ``OUT/models`` (the zoo folder is never written; a baseline the zoo lacks
   is left out and named in the results); without the zoo's base they are all trained here
   with the zoo's recipes (the base: the zoo's one-epoch raw CoBEVT);
3. the paper's step: CoBEVT + ReVQom-S (K=64, n_q=3) initialised from that raw CoBEVT
   (``--init_from``) and fine-tuned ``--steps`` steps with the zoo's recipe (default 100
   steps, lr decaying from 0.001: :data:`~.zoo.FINE_TUNE_STEPS`, :data:`~.zoo.FINE_TUNE_SCHEDULE`);
4. the zoo's longer trainings (:data:`ZOO_ROWS`, from the zoo only, never trained here):
   raw CoBEVT and no collaboration fine-tuned 400 steps, Where2comm trained as CoBEVT at two
   thresholds, OpenCOOD's autoencoder (C/16) and ReVQom-S fine-tuned 400 steps from the
   base, and the best codec's two-stage model (BatchNorm + 3x3 decoder, release 17) with its
   raw control, whole and under a 2 kB budget of network-coded whole-map stage prefixes;
5. every row evaluated on the first ``--max_frames`` test frames (default 100), with
   95 % intervals over the frames;
6. ``OUT/results.md`` (table, ego-visible / collaboration-only AP), ``OUT/rate_accuracy.png``,
   ``OUT/codebook_assignment.png``, ``OUT/bev_detection.png``, ``OUT/timings.json``.

``--quick`` (smoke runs, CI): the ``ci`` data preset (``data/synthetic_opv2v_ci``), the
baselines from the zoo when there is one (else trained 2 batches each), 2 fine-tuning
steps, 2 test frames: numbers that mean nothing, in under 3 minutes.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import shutil
import sys
import time
from pathlib import Path
from typing import Any

from ..cli import run_tool
from ..opencood.tables import CONTEXT_NETWORK_FILE
from .compare import format_value
from .runs import train_model
from .zoo import (AUTOENCODER_FROM_BASE, BASELINE_ADAPTATION_STEPS, CONTROL, FINE_TUNE_BASE,
                  FINE_TUNE_STEPS, FROZEN_NETWORK_BEST_TRY, LONG_CONTROL,
                  LONG_NO_COLLABORATION, LONG_REVQOM, MAP_FILL_NETWORK, SECOND_STAGE_CONTROL, SECOND_STAGES,
                  WHERE2COMM_LONG, ZooEvaluation, ZooModel, revqom_name, train_zoo, zoo_by_name, zoo_hypes)

#: the zoo models of the paper's step (demo name -> zoo name), in training order; trained here
#: when the zoo lacks the base
BASELINES = {"cobevt_raw": FINE_TUNE_BASE, "control": CONTROL, "no_collaboration": "no_collaboration",
             "zoo_revqom_k64": revqom_name(0)}
#: Where2comm's communication thresholds in the demo: its best AP on the zoo's test split
#: (305 kB) and a point near ReVQom-S's bytes (5.6 kB)
WHERE2COMM_THRESHOLDS = (0.03, 0.2)
#: the budget of the best codec's network-coded row, bytes per collaborator and frame
BEST_CODEC_BUDGET = 2048


#: the zoo's own evaluations of its Where2comm at WHERE2COMM_THRESHOLDS (so the demo's rows are
#: made as the zoo's are)
_WHERE2COMM_EVALUATIONS = {t: next(e for e in zoo_by_name()[WHERE2COMM_LONG].evaluations if e.comm_thre == t)
                           for t in WHERE2COMM_THRESHOLDS}


def where2comm_row(threshold: float) -> str:
    """The demo's row of Where2comm at ``threshold`` (one of WHERE2COMM_THRESHOLDS), named
    after the zoo's evaluation tag."""
    return f"where2comm_{_WHERE2COMM_EVALUATIONS[threshold].tag}"


#: the zoo's longer trainings the demo evaluates beside the paper's step (demo row -> the zoo
#: model and its evaluation); taken from the zoo only, left out (and named) when it lacks them
ZOO_ROWS: dict[str, tuple[str, ZooEvaluation]] = {
    "control_long": (LONG_CONTROL, ZooEvaluation()),
    "no_collaboration_long": (LONG_NO_COLLABORATION, ZooEvaluation()),
    **{where2comm_row(t): (WHERE2COMM_LONG, evaluation) for t, evaluation in _WHERE2COMM_EVALUATIONS.items()},
    "autoencoder_c16_long": (AUTOENCODER_FROM_BASE[16], ZooEvaluation()),
    "revqom_k64_long": (LONG_REVQOM, ZooEvaluation()),
    "second_stage_control": (SECOND_STAGE_CONTROL, ZooEvaluation()),
    "best_codec": (SECOND_STAGES[FROZEN_NETWORK_BEST_TRY], ZooEvaluation()),
    "best_codec_budget": (SECOND_STAGES[FROZEN_NETWORK_BEST_TRY],
                          next(e for e in MAP_FILL_NETWORK if e.max_bytes == BEST_CODEC_BUDGET)),
}
_LONG = f"{BASELINE_ADAPTATION_STEPS} steps"
_BEST = "ReVQom-S + BatchNorm + 3x3 decoder (not in the paper), trained alone, then 200 steps with the network"
#: labels of the rows
LABELS = {"cobevt_raw": "CoBEVT (raw features)", "control": "CoBEVT (raw features), the zoo's control",
          "no_collaboration": "No collaboration (ego only)",
          "zoo_revqom_k64": f"CoBEVT + ReVQom-S (K=64, n_q=3), the zoo's ({FINE_TUNE_STEPS} steps)",
          "cobevt_revqom_k64": "CoBEVT + ReVQom-S (K=64, n_q=3), fine-tuned here",
          "control_long": f"CoBEVT (raw features), the zoo's {_LONG}",
          "no_collaboration_long": f"No collaboration (ego only), the zoo's {_LONG}",
          **{where2comm_row(t): f"Where2comm trained as CoBEVT, {_LONG} (threshold {t:g})"
             for t in WHERE2COMM_THRESHOLDS},
          "autoencoder_c16_long": f"CoBEVT + OpenCOOD autoencoder (C/16), the zoo's {_LONG}",
          "revqom_k64_long": f"CoBEVT + ReVQom-S (K=64, n_q=3), the zoo's {_LONG}",
          "second_stage_control": "CoBEVT (raw features), the zoo's 800 + 200 steps",
          "best_codec": f"CoBEVT + {_BEST}",
          "best_codec_budget": f"CoBEVT + {_BEST}, {BEST_CODEC_BUDGET} B budget, network-coded whole-map prefixes"}
#: the rows the rate-accuracy plot joins into one curve (row -> curve); every other row is a
#: point of its own, so that no line joins two different models
CURVES = {**{where2comm_row(t): "Where2comm trained as CoBEVT" for t in WHERE2COMM_THRESHOLDS},
          **dict.fromkeys(("best_codec", "best_codec_budget"), "the best codec, whole map and under a budget")}
#: figure role (see figures.write_demo_figures) -> model name
FIGURE_ROLES = {"revqom": "cobevt_revqom_k64", "raw": "cobevt_raw"}
#: split AP keys written by the evaluation when it separates ego-visible and collaboration-only objects
SPLIT_KEYS = [f"ap{t}_{part}" for part in ("ego_visible", "collab_only") for t in (30, 50, 70)]
DEMO_DATA = "data/synthetic_zoo_demo"
QUICK_DATA = "data/synthetic_opv2v_ci"
#: training scenes of the zoo preset the demo generates (of 100)
DEMO_TRAIN_SCENES = 10


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="revqom-demo", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="ci data, 2 steps, 2 test frames (< 3 min)")
    parser.add_argument("--out", default="results/demo", help="output folder (models under OUT/models)")
    parser.add_argument("--zoo", default="zoo", help="the model zoo to take the baselines from ('' for none)")
    parser.add_argument("--data", help=f"dataset root, generated when not the zoo's (default {DEMO_DATA}; quick: "
                                       f"{QUICK_DATA}); the zoo data (revqom-make-data --preset zoo) is used as it is")
    parser.add_argument("--steps", type=int, help=f"fine-tuning steps of ReVQom-S (default {FINE_TUNE_STEPS}, quick 2)")
    parser.add_argument("--max_frames", type=int, help="evaluate the first N test frames (default 100, quick 2)")
    parser.add_argument("--device", default="", help="cpu, cuda or cuda:N (default: cuda:0 when available, else cpu)")
    parser.add_argument("--num_workers", type=int,
                        help="DataLoader workers for training and evaluation (default 1, so loading overlaps "
                             "the forward pass; quick: 0)")
    args = parser.parse_args(argv)
    for flag in ("steps", "max_frames"):
        if getattr(args, flag) is not None and getattr(args, flag) < 1:
            parser.error(f"--{flag} must be >= 1")
    return args


def generate_data(data: Path, quick: bool) -> None:
    """Write (or find up to date) the demo's data: the ``ci`` preset, or the zoo preset's
    test split with its first :data:`DEMO_TRAIN_SCENES` training scenes."""
    from ..sim import make_preset
    from ..sim.dataset import generate_dataset

    if quick:
        cfg = make_preset("ci")
    else:
        cfg = make_preset("zoo")
        cfg.preset = "zoo (demo subset)"
        train, validate, test = cfg.splits
        cfg.splits = [dataclasses.replace(train, scenarios=DEMO_TRAIN_SCENES), dataclasses.replace(validate, scenarios=1),
                      test]
    generate_dataset(cfg, data, workers=2, progress=not quick)


def is_zoo_data(data: Path) -> bool:
    """``data`` holds the whole zoo data set (``revqom-make-data --preset zoo``), used as it is."""
    from ..formats.yaml_files import load_yaml_file

    protocol = data / "data_protocol.yaml"
    return protocol.is_file() and (load_yaml_file(protocol).get("config") or {}).get("preset") == "zoo"


def copy_from_zoo(source: Path, target: Path) -> bool:
    """Copy a zoo model's config, latest checkpoint and context network (when it has one) into
    ``target``; False (nothing copied) when ``source`` has no config or checkpoint."""
    checkpoints = sorted(source.glob("net_epoch*.pth"))
    if not (source / "config.yaml").is_file() or not checkpoints:
        return False
    target.mkdir(parents=True, exist_ok=True)
    context_network = source / CONTEXT_NETWORK_FILE
    for path in (source / "config.yaml", checkpoints[-1], *([context_network] if context_network.is_file() else [])):
        if not (target / path.name).is_file():
            shutil.copy2(path, target / path.name)
    return True


def baseline_dirs(zoo: Path | None, out: Path) -> dict[str, Path] | None:
    """The baselines the zoo has, copied into ``out/models/<demo name>``, or None when the zoo
    lacks the raw CoBEVT every other model starts from."""
    if zoo is None:
        return None
    found: dict[str, Path] = {}
    for name, zoo_name in BASELINES.items():
        if not copy_from_zoo(zoo / zoo_name, out / "models" / name):
            if name == "cobevt_raw":
                print(f"[demo] the zoo {zoo} has no trained {zoo_name}: training the baselines here instead")
                return None
            print(f"[demo] the zoo {zoo} has no trained {zoo_name}: left out")
            continue
        found[name] = out / "models" / name
    return found


def zoo_row_dirs(zoo: Path | None, out: Path) -> dict[str, Path]:
    """The :data:`ZOO_ROWS` the zoo has (row -> its model copied into ``out/models/<zoo name>``)."""
    if zoo is None:
        print("[demo] no zoo: its longer trainings are left out")
        return {}
    found: dict[str, Path] = {}
    for row, (zoo_name, _) in ZOO_ROWS.items():
        if copy_from_zoo(zoo / zoo_name, out / "models" / zoo_name):
            found[row] = out / "models" / zoo_name
        else:
            print(f"[demo] the zoo {zoo} has no trained {zoo_name}: {LABELS[row]} left out")
    return found


def train_baselines(data: Path, out: Path, quick: bool, device: str, workers: int) -> tuple[dict[str, Path], bool]:
    """Without a zoo: the baselines trained into ``out/models`` with the zoo's recipes, the raw
    CoBEVT as the zoo's one-epoch ``cobevt_raw`` and the others fine-tuned from it (quick: one
    epoch of 2 steps each); their folders, and whether any was trained (not all found)."""
    known = zoo_by_name()
    entries: list[ZooModel] = []
    for name, zoo_name in BASELINES.items():
        entry = known["cobevt_raw" if name == "cobevt_raw" else zoo_name]
        entry = dataclasses.replace(entry, name=name, init_from="cobevt_raw" if entry.init_from else None)
        entries.append(dataclasses.replace(entry, epochs=1, steps=2) if quick else entry)
    trained = train_zoo(entries, data, out / "models", device, workers)
    return {name: out / "models" / name for name in BASELINES}, bool(trained)


def split_table(summaries: list[dict[str, Any]]) -> str:
    """AP on ego-visible and collaboration-only objects, for the summaries that report them ('' if none)."""
    rows = [s for s in summaries if any(k in s for k in SPLIT_KEYS)]
    if not rows:
        return ""
    header = "| Method | bpp | " + " | ".join(
        f"AP@0.{k[2]} {'ego-visible' if 'ego' in k else 'collab-only'}" for k in SPLIT_KEYS) + " |"
    lines = [header, "|" + "---|" * (2 + len(SPLIT_KEYS))]
    for s in rows:
        cells = " | ".join(format_value(s.get(k), ".3f") for k in SPLIT_KEYS)
        lines.append(f"| {s['method']} | {format_value(s.get('bits_per_pixel'), '.1f')} | {cells} |")
    return "\n".join(lines) + "\n"


def write_results(summaries: list[dict[str, Any]], out: Path, timings: dict[str, Any], quick: bool,
                  data: Path) -> None:
    """results.md and rate_accuracy.png from the labelled summaries."""
    from ..plots import rate_accuracy_plot
    from .compare import markdown_table

    table = markdown_table(summaries)
    intervals = "\n".join(f"* {s['method']}: AP@0.5 {format_value(s.get('ap50'), '.3f')}, 95 % interval over the "
                          f"frames {[round(v, 3) if v is not None else None for v in s.get('ap50_ci95') or []]}"
                          for s in summaries)
    text = [
        "# ReVQom demo on the synthetic benchmark" + (" (--quick smoke run: numbers mean nothing)" if quick else ""),
        "",
        f"Test split: `{data / 'test'}`, {summaries[0].get('num_frames', '?')} frames. bpp and bytes are measured "
        "per transmitting agent and frame (docs/opencood.md); 0 for no collaboration.",
        "",
        table,
        intervals,
        "",
    ]
    splits = split_table(summaries)
    if splits:
        text += ["## Ego-visible and collaboration-only objects", "", splits]
    trained = ", ".join(f"{name} {format_value(seconds, '.0f')} s" for name, seconds in timings["train_seconds"].items())
    text += [f"Wall time of this run: {timings['total_seconds']:.0f} s (data {timings['data_seconds']:.0f} s). "
             f"Training: {trained or 'none'}; baselines {timings['baselines']}. Details in timings.json.", ""]
    if timings["left_out"]:
        text += [f"Not in the zoo, so left out: {', '.join(timings['left_out'])}.", ""]
    (out / "results.md").write_text("\n".join(text))
    rate_accuracy_plot(summaries, out / "rate_accuracy.png", title="revqom-demo" + (" --quick" if quick else ""))


def main(argv: list[str] | None = None) -> int:
    """``revqom-demo``; user errors end in one line (exit 2)."""
    return run_tool("revqom-demo", demo_main, argv)


def demo_main(argv: list[str]) -> int:
    args = parse_args(argv)
    from ..opencood import inference
    from ..opencood.shims import require_opencood

    require_opencood()
    start = time.perf_counter()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    data = Path(args.data or (QUICK_DATA if args.quick else DEMO_DATA))
    workers = args.num_workers if args.num_workers is not None else (0 if args.quick else 1)
    steps = args.steps or (2 if args.quick else FINE_TUNE_STEPS)
    max_frames = args.max_frames or (2 if args.quick else 100)
    timings: dict[str, Any] = {"quick": args.quick, "train_seconds": {}, "eval_seconds": {}, "steps": steps}

    t = time.perf_counter()
    if is_zoo_data(data):
        print(f"[demo] using the zoo data in {data}")
    else:
        generate_data(data, args.quick)
    timings["data_seconds"] = time.perf_counter() - t

    t = time.perf_counter()
    zoo = Path(args.zoo) if args.zoo and Path(args.zoo).is_dir() else None
    model_dirs = baseline_dirs(zoo, out)
    timings["baselines"] = f"from {zoo}" if model_dirs is not None else "trained here"
    if model_dirs is None:
        model_dirs, trained = train_baselines(data, out, args.quick, args.device, workers)
        if trained:
            timings["train_seconds"]["baselines"] = time.perf_counter() - t
    row_dirs = zoo_row_dirs(zoo, out)
    timings["left_out"] = [LABELS[name] for name in (*BASELINES, *ZOO_ROWS) if name not in {**model_dirs, **row_dirs}]

    t = time.perf_counter()
    recipe = dataclasses.replace(zoo_by_name()[revqom_name(0)], name="cobevt_revqom_k64", steps=steps)
    hypes_path, _ = zoo_hypes(recipe, data, out)
    model_dirs["cobevt_revqom_k64"] = out / "models" / "cobevt_revqom_k64"
    if train_model(hypes_path, model_dirs["cobevt_revqom_k64"], 1, args.device, model_dirs["cobevt_raw"], workers,
                   validate=False, max_batches=steps, tag="[demo]"):
        timings["train_seconds"]["cobevt_revqom_k64"] = time.perf_counter() - t

    rows = {**{name: (model_dir, ZooEvaluation()) for name, model_dir in model_dirs.items()},
            **{row: (row_dirs[row], ZOO_ROWS[row][1]) for row in row_dirs}}
    summaries = []
    for name, (model_dir, evaluation) in rows.items():
        t = time.perf_counter()
        summary = inference.evaluate(str(model_dir), dataset_dir=str(data / "test"), max_frames=max_frames,
                                     num_workers=workers, device_name=args.device, link=evaluation.link(),
                                     table_frames=evaluation.table_frames, tag=evaluation.tag,
                                     comm_thre=evaluation.comm_thre, score_threshold=evaluation.score_threshold)
        timings["eval_seconds"][name] = time.perf_counter() - t
        summaries.append({**summary, "method": LABELS[name], "family": CURVES.get(name, LABELS[name]),
                          "model_dir": str(model_dir)})
        print(f"[demo] {LABELS[name]}: AP@0.5 {format_value(summary.get('ap50'), '.3f')}, "
              f"{format_value(summary.get('bytes_per_agent_frame'), '.0f')} bytes/agent/frame")

    from .figures import write_demo_figures

    t = time.perf_counter()
    roles = {role: model_dirs[name] for role, name in FIGURE_ROLES.items()}
    timings["figures"] = [str(path) for path in write_demo_figures(roles, out, data / "test", args.device)]
    timings["figures_seconds"] = time.perf_counter() - t
    timings["total_seconds"] = time.perf_counter() - start
    write_results(summaries, out, timings, args.quick, data)
    (out / "summaries.json").write_text(json.dumps(summaries, indent=2, allow_nan=True))
    (out / "timings.json").write_text(json.dumps(timings, indent=2))
    print(f"[demo] wrote {out / 'results.md'}, {out / 'rate_accuracy.png'}, {out / 'timings.json'} "
          f"in {timings['total_seconds']:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
