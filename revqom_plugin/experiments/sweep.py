"""`revqom-sweep`: the K sweep, the ablations and the link experiments on the synthetic data.

    revqom-sweep [--out results/sweep] [--demo results/demo] [--data data/synthetic_opv2v]
                 [--groups k_sweep,link,ego,n_q,c_rr,alpha,recon]

Every ReVQom variant is CoBEVT + ReVQom fine-tuned for the epochs of its hypes file
(``hypes_yaml/synthetic/point_pillar_cobevt_revqom_k*.yaml``: one epoch; no validation
loss, the test split is what is reported) from the raw
CoBEVT model of ``revqom-demo`` (``DEMO/models/cobevt_raw``; trained into
``OUT/models/cobevt_raw`` first when the demo has not run). The variant equal to the
demo's ReVQom-S (K=64, n_q=3, C_rr=8, alpha=0.8, recon_weight=1) reuses the demo's model.

Groups (run in this order; a model whose last checkpoint exists is not trained again,
an evaluation whose summary exists is not run again, so an interrupted sweep resumes):

* ``k_sweep``: K in {4, 16, 64, 256, 1024}, n_q=3, C_rr=8, alpha=0.8; each evaluated
  with fixed-rate messages and with entropy-coded ones (tables fitted on training frames);
* ``link``: on K=64, stage prefixes 1..n_q (also for a model trained with quantizer
  dropout 0.5) and tile packet loss 0/10/30/50 %;
* ``ego``: the K sweep again with ``keep_ego_features: true`` (each ego fuses its own raw
  features, only collaborators' maps are reconstructed);
* ``n_q`` (1-4), ``c_rr`` (2-32, C_r = 64 ... 4), ``alpha`` (0.5/0.8/0.99), ``recon`` (recon_weight 0, the
  paper's losses only, against 1): one option changed from K=64.

Writes ``OUT/sweep.md`` (tables), ``OUT/summaries.json``, ``OUT/timings.json``,
``OUT/k_sweep.png``, ``OUT/ablations.png`` and ``OUT/link.png``. ``--report_only``
writes them from the summaries already there (a partial sweep), training nothing.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..bitstream import OVERHEAD_BYTES_V2
from ..cli import run_tool
from ..errors import UsageError
from ..codec import PLAIN_LINK, Link
from ..opencood.config import ReVQomSettings
from ..opencood.hypes import load_hypes, save_hypes
from ..plots import headless_pyplot, rate_accuracy_plot, save_figure
from .compare import ap_cells, format_value, markdown_table
from .demo import LABELS, WHERE2COMM_THRESHOLDS, ZOO_ROWS, where2comm_row
from .runs import prepare_hypes, train_model

#: defaults of the ablations (the paper's ReVQom-S)
BASE = {"codebook_size": 64, "num_stages": 3, "channel_reduction_ratio": 8, "ema_alpha": 0.8, "recon_weight": 1.0}
#: ablation group -> (revqom option, values)
ABLATIONS: dict[str, tuple[str, list[Any]]] = {
    "n_q": ("num_stages", [1, 2, 3, 4]),
    "c_rr": ("channel_reduction_ratio", [2, 4, 8, 16, 32]),  # C_r = 64 ... 4 of C = 128
    "alpha": ("ema_alpha", [0.5, 0.8, 0.99]),
    "recon": ("recon_weight", [0.0, 1.0]),  # our reconstruction loss against the paper's losses only
}
K_VALUES = [4, 16, 64, 256, 1024]
TILE_LOSSES = [0.0, 0.1, 0.3, 0.5]
#: tile edge in feature-map pixels for the loss experiment (a 64 x 64 map: 64 tiles per stage)
TILE_SIZE = 8
#: training frames the entropy tables are fitted on
TABLE_FRAMES = 40
#: quantizer dropout of the adaptive-bitrate model
DROPOUT = 0.5
GROUPS = ["k_sweep", "link", "ego", *ABLATIONS]
#: revqom options of the ``ego`` group (on top of each K)
OWN_EGO = {"keep_ego_features": True}


@dataclass(frozen=True)
class Variant:
    """One ReVQom model of the sweep: ``options`` override the K=64 block."""

    options: dict[str, Any] = field(default_factory=dict)

    @property
    def block(self) -> dict[str, Any]:
        return {**BASE, **self.options}

    @property
    def name(self) -> str:
        b = self.block
        name = f"revqom_k{b['codebook_size']}_nq{b['num_stages']}_crr{b['channel_reduction_ratio']}_a{b['ema_alpha']}"
        name += f"_rw{b['recon_weight']}" if b["recon_weight"] != BASE["recon_weight"] else ""
        name += f"_qd{b['quantizer_dropout']}" if b.get("quantizer_dropout") else ""
        return name + ("_ego" if b.get("keep_ego_features") else "")

    @property
    def stem(self) -> str:
        """The shipped hypes file it starts from (the K sweep has one per K)."""
        return f"point_pillar_cobevt_revqom_k{self.block['codebook_size']}"


@dataclass(frozen=True)
class Evaluation:
    """One evaluation of a model: ``tag`` '' is the plain one (fixed-rate, no loss)."""

    tag: str = ""
    coding: str = "fixed"
    num_stages: int | None = None
    tile_loss: float = 0.0

    def link(self) -> Link:
        """The :class:`~revqom_plugin.codec.Link` (the plain link for the plain evaluation)."""
        if not self.tag:
            return PLAIN_LINK
        return Link(coding=self.coding, num_stages=self.num_stages, tile_loss=self.tile_loss, tile_size=TILE_SIZE)


PLAIN = Evaluation()
ENTROPY = Evaluation("entropy", coding="entropy")
CONTEXT = Evaluation("context", coding="context")


def plan(groups: list[str]) -> list[tuple[str, Variant, list[Evaluation]]]:
    """(group, variant, evaluations) in run order; a variant may appear in several groups.

    The ablations run round-robin over their groups, values away from the default first
    (n_q 1, C_rr 4, alpha 0.5, n_q 2, ...), so a sweep stopped early covers every group.
    """
    steps: list[tuple[str, Variant, list[Evaluation]]] = []
    if "k_sweep" in groups:
        for k in K_VALUES:
            codings = [PLAIN, ENTROPY, CONTEXT] if k == BASE["codebook_size"] else [PLAIN, ENTROPY]
            steps.append(("k_sweep", Variant({"codebook_size": k}), codings))
    if "link" in groups:
        for variant in (Variant(), Variant({"quantizer_dropout": DROPOUT})):
            prefixes = [Evaluation(f"prefix{s}", num_stages=s) for s in range(1, BASE["num_stages"])]
            steps.append(("prefix", variant, [PLAIN, *prefixes]))
        losses = [Evaluation(f"loss{round(100 * p)}", tile_loss=p) for p in TILE_LOSSES]
        steps.append(("tile_loss", Variant(), losses))
    if "ego" in groups:
        steps += [("ego", Variant({"codebook_size": k, **OWN_EGO}), [PLAIN]) for k in K_VALUES]
    queues = []
    for group in (g for g in ABLATIONS if g in groups):
        key, values = ABLATIONS[group]
        default = BASE[key]
        ordered = sorted(values, key=lambda v: (v == default, -distance_from_default(v, default)))
        queues.append([(group, Variant({key: value}), [PLAIN]) for value in ordered])
    while any(queues):
        for queue in queues:
            if queue:
                steps.append(queue.pop(0))
    return steps


def base_settings() -> str:
    """The sweep's fixed settings, as the report's headings write them."""
    return (f"n_q = {BASE['num_stages']}, C_rr = {BASE['channel_reduction_ratio']}, alpha = {BASE['ema_alpha']}, "
            f"recon_weight = {BASE['recon_weight']:g}")


def distance_from_default(value: float, default: float) -> float:
    """How far an ablation value lies from the default: |log ratio|, infinite for 0."""
    if value == default:
        return 0.0
    if value <= 0 or default <= 0:
        return math.inf
    return abs(math.log(value / default))


def summary_path(model_dir: Path, tag: str) -> Path:
    return model_dir / (f"eval_summary_{tag}.json" if tag else "eval_summary.json")


def evaluate_cached(model_dir: Path, evaluation: Evaluation, test_dir: Path, args: argparse.Namespace,
                    comm_thre: float | None = None) -> dict:
    """The evaluation's summary, run only when no summary for this test split (and Where2comm
    threshold ``comm_thre``) exists."""
    from ..opencood import inference

    path = summary_path(model_dir, evaluation.tag)
    if path.is_file():
        summary = json.loads(path.read_text())
        current = "gt_range" in summary  # scored on the hypes' range (stack.evaluation_gt_range)
        if current and summary.get("dataset") == str(test_dir) and summary.get("num_frames") \
                and args.max_frames is None and summary.get("comm_thre") == comm_thre:
            return summary
    print(f"[sweep] evaluating {model_dir.name} {evaluation.tag or 'plain'}")
    link = evaluation.link()
    return inference.evaluate(str(model_dir), dataset_dir=str(test_dir), max_frames=args.max_frames,
                              num_workers=args.num_workers, device_name=args.device, link=link,
                              table_frames=table_frames(link, args.quick),
                              tag=evaluation.tag, comm_thre=comm_thre)


def table_frames(link: Link, quick: bool) -> int:
    """Training frames to fit entropy tables on (0 for fixed-rate messages)."""
    if link.coding in (None, "fixed"):
        return 0
    return 2 if quick else TABLE_FRAMES


def variant_hypes(variant: Variant, data: Path, out: Path) -> tuple[Path, int]:
    """The variant's hypes file (its stem with the revqom options applied) under ``out/hypes``."""
    path, epochs = prepare_hypes(variant.stem, data, out / "hypes")
    hypes = load_hypes(path)
    hypes["name"] = f"synthetic_cobevt_{variant.name}"
    hypes["model"]["args"]["revqom"].update(variant.options)
    target = out / "hypes" / f"{variant.name}.yaml"
    save_hypes(hypes, target)
    path.unlink()
    return target, epochs


def reusable_demo_model(demo: Path | None, variant: Variant, epochs: int) -> Path | None:
    """The demo's ReVQom-S dir when it was trained with exactly this variant's options."""
    if demo is None:
        return None
    model_dir = demo / "models" / "cobevt_revqom_k64"
    config = model_dir / "config.yaml"
    if not (config.is_file() and (model_dir / f"net_epoch{epochs}.pth").is_file()):
        return None
    settings = ReVQomSettings.from_block(load_hypes(config)["model"]["args"].get("revqom"))
    wanted = {"quantizer_dropout": 0.0, "keep_ego_features": False, **variant.block}
    return model_dir if all(getattr(settings, k) == v for k, v in wanted.items()) else None


def demo_train_seconds(demo: Path, name: str) -> float | None:
    """Training wall time of a demo model, from the demo's timings.json."""
    path = demo / "timings.json"
    return json.loads(path.read_text())["train_seconds"].get(name) if path.is_file() else None


def raw_model(args: argparse.Namespace, data: Path, out: Path, timings: dict) -> Path:
    """The raw CoBEVT model every variant starts from (the demo's, or trained here)."""
    hypes_path, epochs = prepare_hypes("point_pillar_cobevt", data, out / "hypes")
    epochs = 1 if args.quick else epochs  # as revqom-demo --quick
    if args.demo:
        demo_raw = Path(args.demo) / "models" / "cobevt_raw"
        if (demo_raw / f"net_epoch{epochs}.pth").is_file():
            return demo_raw
    model_dir = out / "models" / "cobevt_raw"
    timed_training("cobevt_raw", hypes_path, model_dir, epochs, None, args, timings)
    return model_dir


def timed_training(name: str, hypes_path: Path, model_dir: Path, epochs: int, init_from: Path | None,
                   args: argparse.Namespace, timings: dict) -> None:
    start = time.perf_counter()
    if train_model(hypes_path, model_dir, epochs, args.device, init_from, args.num_workers, validate=False,
                   max_batches=2 if args.quick else None, tag="[sweep]"):
        timings["train_seconds"][name] = time.perf_counter() - start


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="revqom-sweep", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true",
                        help="smoke run: ci data (from revqom-demo --quick), 2 batches per model, tables from 2 frames")
    parser.add_argument("--out", default="results/sweep")
    parser.add_argument("--demo", default="results/demo", help="revqom-demo output to reuse models from ('' for none)")
    parser.add_argument("--data", help="dataset root (default data/synthetic_opv2v, quick: data/synthetic_opv2v_ci)")
    parser.add_argument("--groups", default=",".join(GROUPS), help=f"comma-separated subset of {','.join(GROUPS)}")
    parser.add_argument("--max_frames", type=int, help="evaluate only the first N test frames (not cached)")
    parser.add_argument("--report_only", action="store_true",
                        help="train and evaluate nothing: tables and plots from the summaries already written")
    parser.add_argument("--num_workers", type=int, help="DataLoader workers (default 1, quick: 0)")
    parser.add_argument("--device", default="", help="cpu, cuda or cuda:N (default: cuda:0 when available, else cpu)")
    args = parser.parse_args(argv)
    if args.report_only and not args.demo:
        parser.error("--report_only reads the raw model from --demo")
    if args.num_workers is None:
        args.num_workers = 0 if args.quick else 1
    unknown = set(args.groups.split(",")) - set(GROUPS)
    if unknown:
        parser.error(f"unknown groups {sorted(unknown)}; choose from {GROUPS}")
    return args


def main(argv: list[str] | None = None) -> int:
    """``revqom-sweep``; user errors end in one line (exit 2)."""
    return run_tool("revqom-sweep", sweep_main, argv)


def sweep_main(argv: list[str]) -> int:
    args = parse_args(argv)
    from ..opencood.shims import require_opencood

    require_opencood()
    out = Path(args.out)
    data = Path(args.data or ("data/synthetic_opv2v_ci" if args.quick else "data/synthetic_opv2v"))
    test_dir = data / "test"
    if not (data / "train").is_dir() or not test_dir.is_dir():
        raise UsageError(f"{data} has no train/ and test/ split: run revqom-make-data --preset small --out {data}")
    out.mkdir(parents=True, exist_ok=True)
    timings_path = out / "timings.json"
    timings = json.loads(timings_path.read_text()) if timings_path.is_file() else {"train_seconds": {}}
    raw = Path(args.demo) / "models" / "cobevt_raw" if args.report_only else raw_model(args, data, out, timings)
    demo = Path(args.demo) if args.demo else None
    results: list[dict[str, Any]] = []
    for group, variant, evaluations in plan(args.groups.split(",")):
        hypes_path, epochs = variant_hypes(variant, data, out)
        epochs = 1 if args.quick else epochs
        reused = reusable_demo_model(demo, variant, epochs)
        if reused is not None:
            timings["train_seconds"].setdefault(variant.name, demo_train_seconds(demo, reused.name))
        model_dir = reused or out / "models" / variant.name
        if not args.report_only:
            timed_training(variant.name, hypes_path, model_dir, epochs, raw, args, timings)
            timings_path.write_text(json.dumps(timings, indent=2))
        for evaluation in evaluations:
            if args.report_only and not summary_path(model_dir, evaluation.tag).is_file():
                continue
            summary = evaluate_cached(model_dir, evaluation, test_dir, args)
            results.append({**summary, "group": group, "variant": variant.name, "options": variant.block,
                            "evaluation": evaluation.tag or "plain", "model_dir": str(model_dir),
                            "train_seconds": timings["train_seconds"].get(variant.name)})
    baselines = [{**evaluate_cached(d, PLAIN, test_dir, args, comm_thre=comm_thre), "method": label}
                 for d, label, comm_thre in baseline_dirs(demo, raw)
                 if not args.report_only or summary_path(d, "").is_file()]
    (out / "summaries.json").write_text(json.dumps({"variants": results, "baselines": baselines}, indent=2))
    write_report(results, baselines, out)
    print(f"[sweep] wrote {out / 'sweep.md'}")
    return 0


#: the demo's Where2comm row put beside the sweep (its threshold of best AP on the zoo's test split)
WHERE2COMM_REFERENCE = where2comm_row(WHERE2COMM_THRESHOLDS[0])


def baseline_dirs(demo: Path | None, raw: Path) -> list[tuple[Path, str, float | None]]:
    """Reference models to put beside the sweep, each with its row label and Where2comm
    threshold (None for the others): raw CoBEVT, and from the demo (where it has them) the
    zoo's Where2comm and no collaboration."""
    references = [(raw, LABELS.get(raw.name, raw.name), None)]
    if demo is not None:
        where2comm, evaluation = ZOO_ROWS[WHERE2COMM_REFERENCE]
        references += [(demo / "models" / where2comm, LABELS[WHERE2COMM_REFERENCE], evaluation.comm_thre),
                       (demo / "models" / "no_collaboration", LABELS["no_collaboration"], None)]
    return [(d, label, comm_thre) for d, label, comm_thre in references
            if (d / "config.yaml").is_file() and list(d.glob("net_epoch*.pth"))]


# ---------------------------------------------------------------------- report
def rows(results: list[dict], group: str, evaluation: str = "plain") -> list[dict]:
    return [r for r in results if r["group"] == group and r["evaluation"] == evaluation]


def payload_bits_per_pixel(summary: dict) -> float | None:
    """Entropy-coded bits per pixel without the 54 bytes of version-2 header and CRC."""
    total, size = summary.get("bits_per_pixel"), summary.get("bytes_per_agent_frame")
    return total * (size - OVERHEAD_BYTES_V2) / size if total and size else None


def k_sweep_table(results: list[dict]) -> str:
    """Per K: nominal and measured fixed-rate bits, entropy-coded bits, index entropy, AP."""
    lines = ["| K | n_q log2 K | fixed-rate bytes/msg | order-0 ANS bytes/msg | context ANS bytes/msg | "
             "coded bpp (order-0, with header) | coded payload bpp | table entropy bpp | payload / table | "
             "index entropy bpp | fixed / order-0 | AP@0.3 | AP@0.5 | AP@0.7 | AP@0.5 collab-only | "
             "encode+decode ms/msg (order-0) | train s |",
             "|" + "---|" * 17]
    coded = {r["variant"]: r for r in rows(results, "k_sweep", "entropy")}
    context = {r["variant"]: r for r in rows(results, "k_sweep", "context")}
    for r in rows(results, "k_sweep"):
        e, c = coded.get(r["variant"], {}), context.get(r["variant"], {})
        fixed, order0 = r.get("bytes_per_agent_frame"), e.get("bytes_per_agent_frame")
        payload, table = payload_bits_per_pixel(e), e.get("table_entropy_bits_per_pixel")
        ms = e["encode_ms_per_message"] + e["decode_ms_per_message"] if "encode_ms_per_message" in e else None
        lines.append(
            f"| {r['K']} | {format_value(r.get('nominal_bits_per_pixel'), '.0f')} | {format_value(fixed, '.0f')} | "
            f"{format_value(order0, '.0f')} | {format_value(c.get('bytes_per_agent_frame'), '.0f')} | "
            f"{format_value(e.get('bits_per_pixel'), '.2f')} | {format_value(payload, '.2f')} | "
            f"{format_value(table, '.2f')} | {format_value(payload / table if payload and table else None, '.3f')} | "
            f"{format_value(r.get('index_entropy_bits_per_pixel'), '.2f')} | "
            f"{format_value(fixed / order0 if fixed and order0 else None, '.1f')} | "
            f"{ap_cells(r)} | {format_value(r.get('ap50_collab_only'), '.3f')} | "
            f"{format_value(ms, '.1f')} | {format_value(r.get('train_seconds'), '.0f')} |")
    return "\n".join(lines) + "\n"


def ablation_table(results: list[dict]) -> str:
    lines = ["| ablation | value | bpp (measured) | bytes/msg | AP@0.3 | AP@0.5 | AP@0.7 | AP@0.5 collab-only | train s |",
             "|" + "---|" * 9]
    for group, (key, _) in ABLATIONS.items():
        for r in rows(results, group):
            lines.append(
                f"| {group} | {r['options'][key]} | {format_value(r.get('bits_per_pixel'), '.2f')} | "
                f"{format_value(r.get('bytes_per_agent_frame'), '.0f')} | {ap_cells(r)} | "
                f"{format_value(r.get('ap50_collab_only'), '.3f')} | {format_value(r.get('train_seconds'), '.0f')} |")
    return "\n".join(lines) + "\n"


def own_ego_table(results: list[dict]) -> str:
    """Per K: AP with the ego's own features against the K sweep's (reconstructed ego)."""
    lines = ["| K | bytes/msg | AP@0.3 | AP@0.5 | AP@0.7 | AP@0.5 ego reconstructed (K sweep) | difference | "
             "AP@0.5 ego-visible | train s |", "|" + "---|" * 9]
    reconstructed = {r["K"]: r for r in rows(results, "k_sweep")}
    for r in rows(results, "ego"):
        other = reconstructed.get(r["K"], {}).get("ap50")
        difference = r["ap50"] - other if other is not None else None
        lines.append(
            f"| {r['K']} | {format_value(r.get('bytes_per_agent_frame'), '.0f')} | {ap_cells(r)} | "
            f"{format_value(other, '.3f')} | {format_value(difference, '+.3f')} | "
            f"{format_value(r.get('ap50_ego_visible'), '.3f')} | {format_value(r.get('train_seconds'), '.0f')} |")
    return "\n".join(lines) + "\n"


def link_table(results: list[dict]) -> str:
    """AP against bytes for stage prefixes and tile loss."""
    lines = ["| experiment | model | stages sent | tile loss | packets lost | bytes sent/msg | AP@0.3 | AP@0.5 | AP@0.7 |",
             "|" + "---|" * 9]
    for r in [r for r in results if r["group"] in ("prefix", "tile_loss")]:
        stages = (r.get("link") or {}).get("num_stages") or r["options"]["num_stages"]
        dropout = r["options"].get("quantizer_dropout")
        lost = r.get("lost_fraction")
        lines.append(
            f"| {r['group']} | K=64{f', dropout {dropout}' if dropout else ''} | {stages} | "
            f"{format_value((r.get('link') or {}).get('tile_loss'), '.0%')} | {format_value(lost, '.1%')} | "
            f"{format_value(r.get('bytes_per_agent_frame'), '.0f')} | {ap_cells(r)} |")
    return "\n".join(lines) + "\n"


def write_report(results: list[dict], baselines: list[dict], out: Path) -> None:
    """sweep.md and the three plots from whatever the sweep has evaluated so far."""
    text = ["# ReVQom sweep on the synthetic test split", "",
            "Bytes are measured per transmitting agent and frame from the real messages (v1 fixed-rate: "
            "38 bytes of header and CRC; v2 entropy-coded); bpp divides by the pixels of the fused feature map.", ""]
    if baselines:
        text += ["## Reference models", "", markdown_table(baselines)]
    if rows(results, "k_sweep"):
        text += [f"## K sweep ({base_settings()})", "", k_sweep_table(results)]
        rate_accuracy_plot(baselines + rows(results, "k_sweep"), out / "k_sweep.png")
    if rows(results, "ego"):
        text += ["## The ego keeps its own features (`keep_ego_features: true`, otherwise as the K sweep)", "",
                 own_ego_table(results)]
    if any(r["group"] in ABLATIONS for r in results):
        text += [f"## Ablations (one option changed from K = 64, {base_settings()})", "",
                 ablation_table(results)]
        ablation_plot(results, out / "ablations.png")
    if any(r["group"] in ("prefix", "tile_loss") for r in results):
        text += [f"## Stage prefixes and tile loss (K = 64; {TILE_SIZE} x {TILE_SIZE}-pixel tiles, "
                 "lost collaborator pixels fall back to the ego's features)", "", link_table(results)]
        link_plot(results, out / "link.png")
    (out / "sweep.md").write_text("\n".join(text))


def ablation_plot(results: list[dict], path: Path) -> None:
    """AP@0.5 against each ablated option, one panel per ablation, bpp annotated."""
    plt = headless_pyplot()

    fig, axes = plt.subplots(1, len(ABLATIONS), figsize=(4.0 * len(ABLATIONS), 3.4), sharey=True)
    for ax, (group, (key, _)) in zip(axes, ABLATIONS.items()):
        points = sorted(rows(results, group), key=lambda r: r["options"][key])
        xs = [r["options"][key] for r in points]
        ax.plot(xs, [r["ap50"] for r in points], marker="s", label="AP@0.5")
        ax.plot(xs, [r["ap30"] for r in points], marker="o", label="AP@0.3")
        for r in points:
            ax.annotate(f"{r['bits_per_pixel']:.0f} bpp", (r["options"][key], r["ap50"]),
                        textcoords="offset points", xytext=(3, -11), fontsize=7)
        if group == "c_rr":
            ax.set_xscale("log", base=2)
        ax.set_xlabel(key)
        ax.grid(True, alpha=0.3)
    axes[0].set_ylabel("average precision")
    axes[0].legend()
    save_figure(fig, path)


def link_plot(results: list[dict], path: Path) -> None:
    """Left: AP@0.5 against bytes sent for stage prefixes; right: AP@0.5 against tile loss."""
    plt = headless_pyplot()

    fig, (left, right) = plt.subplots(1, 2, figsize=(9.0, 3.6))
    prefix = [r for r in results if r["group"] == "prefix"]
    for variant in dict.fromkeys(r["variant"] for r in prefix):
        points = sorted((r for r in prefix if r["variant"] == variant), key=lambda r: r["bytes_per_agent_frame"])
        dropout = points[0]["options"].get("quantizer_dropout")
        left.plot([r["bytes_per_agent_frame"] for r in points], [r["ap50"] for r in points], marker="s",
                  label=f"trained with quantizer dropout {dropout}" if dropout else "trained without dropout")
    left.set_xlabel("bytes sent per collaborator and frame")
    left.set_ylabel("AP@0.5")
    left.set_title("stage prefixes 1..n_q")
    left.legend(fontsize=7)
    losses = sorted((r for r in results if r["group"] == "tile_loss"), key=lambda r: r["link"]["tile_loss"])
    right.plot([100 * r["link"]["tile_loss"] for r in losses], [r["ap50"] for r in losses], marker="s")
    right.set_xlabel("tile packets lost (%)")
    right.set_title("tile loss, fallback to ego features")
    for ax in (left, right):
        ax.grid(True, alpha=0.3)
    save_figure(fig, path)


if __name__ == "__main__":
    sys.exit(main())
