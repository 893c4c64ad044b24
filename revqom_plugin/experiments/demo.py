"""`revqom-demo`: synthetic data -> raw CoBEVT -> ReVQom-S -> baselines -> a results table.

    revqom-demo [--quick] [--out results/demo] [--data data/synthetic_opv2v] [--epochs N]

Steps (each one skipped when its output is already there, so an interrupted run resumes):

1. generate the synthetic OPV2V-format data (``revqom-make-data``, cached by its protocol);
2. train CoBEVT with raw features (8 epochs), then CoBEVT + ReVQom-S (K=64, n_q=3,
   C_rr=16, alpha=0.8; 1 epoch) and Where2comm (2 epochs; same backbone and head)
   initialised from it (``--init_from``), and the single-agent no-collaboration
   baseline (8 epochs; ``hypes_yaml/synthetic/``); a model whose final
   ``net_epochN.pth`` exists is not trained again;
3. evaluate each on the test split (``inference.evaluate``);
4. write ``OUT/results.md`` (paper-style table, plus ego-visible / collaboration-only AP
   when the evaluation reports them), ``OUT/rate_accuracy.png``, ``OUT/timings.json``
   (training times of models trained by an earlier run are kept from its timings.json),
   ``OUT/codebook_assignment.png`` and ``OUT/bev_detection.png``
   (:func:`revqom_plugin.opencood.figures.write_demo_figures`).

``--quick`` (smoke runs, CI): the ``ci`` data preset in its own folder
(``data/synthetic_opv2v_ci``), one epoch of at most 2 batches per model, the same grid.
Model dirs go to ``OUT/models/<name>``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

from ..cli import run_tool
from ..opencood.hypes import load_hypes, save_hypes
from ..shipped_hypes import shipped_hypes_file
from .compare import format_value

#: (model name, hypes file stem, row label, init_from model name or None), in training order
MODELS: list[tuple[str, str, str, str | None]] = [
    ("cobevt_raw", "point_pillar_cobevt", "CoBEVT (raw features)", None),
    ("cobevt_revqom_k64", "point_pillar_cobevt_revqom_k64", "CoBEVT + ReVQom-S (K=64, n_q=3)", "cobevt_raw"),
    ("where2comm", "point_pillar_where2comm", "Where2comm", "cobevt_raw"),
    ("no_collaboration", "point_pillar_no_collaboration", "No collaboration (ego only)", None),
]

#: figure role (see figures.write_demo_figures) -> model name
FIGURE_ROLES = {"revqom": "cobevt_revqom_k64", "raw": "cobevt_raw"}

#: split AP keys written by the evaluation when it separates ego-visible and collaboration-only objects
SPLIT_KEYS = [f"ap{t}_{part}" for part in ("ego_visible", "collab_only") for t in (30, 50, 70)]


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="revqom-demo", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="ci data, 1 epoch of 2 batches per model (< 3 min)")
    parser.add_argument("--out", default="results/demo", help="output folder (models under OUT/models)")
    parser.add_argument("--data", help="dataset root (default data/synthetic_opv2v, quick: data/synthetic_opv2v_ci)")
    parser.add_argument("--epochs", type=int, help="epochs per model (default: the hypes file's; quick: 1)")
    parser.add_argument("--max_frames", type=int, help="evaluate only the first N test frames")
    parser.add_argument("--device", default="cpu", help="cpu or cuda")
    parser.add_argument("--num_workers", type=int,
                        help="DataLoader workers for training and evaluation (default 1, so loading overlaps "
                             "the forward pass; quick: 0)")
    return parser.parse_args(argv)


def generate_data(data: Path, quick: bool) -> None:
    """Write (or find up to date) the synthetic dataset; raises on failure."""
    from revqom_plugin.sim import cli

    code = cli.main(["--preset", "ci" if quick else "small", "--out", str(data), "--no-progress"])
    if code != 0:
        raise RuntimeError(f"data generation into {data} failed (exit code {code})")


def prepare_hypes(stem: str, data: Path, out: Path) -> tuple[Path, int]:
    """Copy the shipped ``hypes_yaml/synthetic/<stem>.yaml`` pointed at ``data``; returns the path and its epochs."""
    hypes = load_hypes(shipped_hypes_file(f"synthetic/{stem}.yaml"))
    hypes["root_dir"] = str(data / "train")
    hypes["validate_dir"] = str(data / "validate")
    out.mkdir(parents=True, exist_ok=True)
    path = out / f"{stem}.yaml"
    save_hypes(hypes, path)
    return path, int(hypes["train_params"]["epoches"])


def train_model(hypes_path: Path, model_dir: Path, epochs: int, quick: bool, device: str,
                init_from: Path | None, num_workers: int = 0, validate: bool = True) -> bool:
    """Train unless ``net_epoch<epochs>.pth`` exists (or resume a partial run); True when it trained.
    ``validate``: compute the validation loss after each epoch."""
    from ..opencood import train

    if (model_dir / f"net_epoch{epochs}.pth").is_file():
        print(f"[demo] {model_dir.name}: net_epoch{epochs}.pth exists, not trained again")
        return False
    common = ["--epochs", str(epochs), "--num_workers", str(num_workers), "--device", device]
    if quick:
        common += ["--max_batches", "2"]
    if not validate:
        common.append("--no_validation")
    if list(model_dir.glob("net_epoch*.pth")):
        argv = ["--model_dir", str(model_dir), *common]  # resume a partial run
    else:
        argv = ["--hypes_yaml", str(hypes_path), "--out", str(model_dir), *common]
        if init_from is not None:
            argv += ["--init_from", str(init_from)]
    print(f"[demo] training {model_dir.name}: revqom-train {' '.join(argv)}")
    train.train_main(argv)
    if not (model_dir / f"net_epoch{epochs}.pth").is_file():
        raise RuntimeError(f"training {model_dir} wrote no net_epoch{epochs}.pth")
    return True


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
    text = [
        "# ReVQom demo on synthetic OPV2V-format data" + (" (--quick smoke run: numbers mean nothing)" if quick else ""),
        "",
        f"Test split: `{data / 'test'}`, {summaries[0].get('num_frames', '?')} frames. bpp and bytes are measured "
        "per transmitting agent and frame (docs/opencood.md); 0 for no collaboration.",
        "",
        table,
    ]
    splits = split_table(summaries)
    if splits:
        text += ["## Ego-visible and collaboration-only objects", "", splits]
    trained = ", ".join(f"{name} {format_value(seconds, '.0f')} s" for name, seconds in timings["train_seconds"].items())
    text += [f"Wall time of this run: {timings['total_seconds']:.0f} s. Training wall times: {trained} "
             "(kept from an earlier run for models not trained again; details in timings.json).", ""]
    (out / "results.md").write_text("\n".join(text))
    rate_accuracy_plot(summaries, out / "rate_accuracy.png")


def _figures(model_dirs: dict[str, Path], out: Path, dataset_dir: Path) -> list[Path]:
    """Codebook-assignment figure of the ReVQom model and a BEV detection picture."""
    from .figures import write_demo_figures

    roles = {role: model_dirs[name] for role, name in FIGURE_ROLES.items() if name in model_dirs}
    return write_demo_figures(roles, out, dataset_dir)


def main(argv: list[str] | None = None) -> int:
    """``revqom-demo``; user errors end in one line (exit 2)."""
    return run_tool("revqom-demo", demo_main, argv)


def demo_main(argv: list[str]) -> int:
    args = parse_args(argv)
    from ..opencood import inference
    from ..opencood.shims import apply_compat_shims

    apply_compat_shims()
    start = time.perf_counter()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    data = Path(args.data or ("data/synthetic_opv2v_ci" if args.quick else "data/synthetic_opv2v"))
    workers = args.num_workers if args.num_workers is not None else (0 if args.quick else 1)
    previous = json.loads((out / "timings.json").read_text()) if (out / "timings.json").is_file() else {}
    timings: dict[str, Any] = {"quick": args.quick, "train_seconds": {}, "trained_this_run": [], "eval_seconds": {}}

    t = time.perf_counter()
    generate_data(data, args.quick)
    timings["data_seconds"] = time.perf_counter() - t

    model_dirs: dict[str, Path] = {}
    labels: dict[str, str] = {}
    for name, stem, label, init in MODELS:
        hypes_path, file_epochs = prepare_hypes(stem, data, out / "hypes")
        epochs = args.epochs or (1 if args.quick else file_epochs)
        model_dir = out / "models" / name
        t = time.perf_counter()
        trained = train_model(hypes_path, model_dir, epochs, args.quick, args.device,
                              model_dirs[init] if init else None, workers)
        if trained:
            timings["train_seconds"][name] = time.perf_counter() - t
            timings["trained_this_run"].append(name)
        else:  # trained by an earlier run (its time kept) or by hand (None)
            timings["train_seconds"][name] = previous.get("train_seconds", {}).get(name)
        model_dirs[name], labels[name] = model_dir, label

    summaries = []
    for name, model_dir in model_dirs.items():
        t = time.perf_counter()
        summary = inference.evaluate(str(model_dir), dataset_dir=str(data / "test"), max_frames=args.max_frames,
                                     num_workers=workers, device_name=args.device)
        timings["eval_seconds"][name] = time.perf_counter() - t
        summaries.append({**summary, "method": labels[name], "model_dir": str(model_dir)})
        print(f"[demo] {labels[name]}: AP@0.5 {format_value(summary.get('ap50'), '.3f')}, "
              f"{format_value(summary.get('bytes_per_agent_frame'), '.0f')} bytes/agent/frame")

    t = time.perf_counter()
    timings["figures"] = [str(path) for path in _figures(model_dirs, out, data / "test")]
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
