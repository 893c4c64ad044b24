"""`revqom-compare`: a paper-style table and a rate-accuracy plot from several evaluated model dirs.

    revqom-compare logs/raw logs/revqom_k64 logs/where2comm --out results/compare
    revqom-compare logs/revqom_k64 --tag entropy --out results/entropy     # eval_summary_entropy.json
    revqom-compare logs/raw logs/revqom_k64/eval_summary_loss10.json ...   # one file per entry

Reads each dir's ``eval_summary.json`` (written by ``revqom-infer``; with ``--tag T``
``eval_summary_T.json``, as ``revqom-infer --tag T`` writes it; an entry may also name a
summary file itself) and writes ``OUT/compare.md`` and ``OUT/rate_accuracy.png``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

from ..cli import run_tool
from ..errors import UsageError
from ..plots import rate_accuracy_plot


def load_summaries(entries: list[str], tag: str = "") -> list[dict[str, Any]]:
    """The evaluation summaries of model dirs (``eval_summary[_tag].json`` inside) or of
    summary files named directly; each gets ``model_dir`` and ``summary_file``."""
    summaries = []
    for entry in entries:
        path = Path(entry)
        if path.is_dir():
            path = path / (f"eval_summary_{tag}.json" if tag else "eval_summary.json")
        if not path.is_file():
            hint = f" --tag {tag}" if tag else ""
            raise UsageError(f"{path} not found: run revqom-infer --model_dir {path.parent}{hint} first")
        try:
            summary = json.loads(path.read_text())
        except json.JSONDecodeError as error:
            raise UsageError(f"{path} is not an evaluation summary (invalid JSON: {error})") from error
        if not isinstance(summary, dict) or "bytes_per_agent_frame" not in summary:
            raise UsageError(f"{path} is not an evaluation summary written by revqom-infer")
        summary["model_dir"] = str(path.parent)
        summary["summary_file"] = path.name
        summaries.append(summary)
    return summaries


def format_value(value: Any, spec: str) -> str:
    """``format(value, spec)``, or "-" for None and NaN."""
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "-"
    return format(value, spec)


def ap_cells(summary: dict[str, Any]) -> str:
    """``AP@0.3 | AP@0.5 | AP@0.7`` table cells of a summary ("-" where missing)."""
    return " | ".join(format_value(summary.get(key), ".3f") for key in ("ap30", "ap50", "ap70"))


def method_label(summary: dict[str, Any]) -> str:
    """The summary's method, with the evaluation's tag when it came from ``eval_summary_<tag>.json``."""
    name = str(summary.get("summary_file", "eval_summary.json"))
    tag = name.removeprefix("eval_summary").removesuffix(".json").lstrip("_")
    return f"{summary['method']} [{tag}]" if tag else str(summary["method"])


def markdown_table(summaries: list[dict[str, Any]]) -> str:
    """Method, K, bpp, AP@0.3/0.5/0.7, compression; sorted by measured bits.

    When the evaluations carry the visibility split (synthetic data), AP@0.5 on
    ego-visible and on collaboration-only objects are added.
    """
    split = any("ap50_ego_visible" in s for s in summaries)
    header = "| Method | K | bpp | bytes/agent/frame | AP@0.3 | AP@0.5 | AP@0.7 |"
    rule = "|---|---|---|---|---|---|---|"
    if split:
        header += " AP@0.5 ego-visible | AP@0.5 collab-only |"
        rule += "---|---|"
    lines = [header + " Compr. |", rule + "---|"]
    for s in sorted(summaries, key=lambda s: -s.get("bytes_per_agent_frame", 0.0)):
        ratio = s.get("compression_ratio")
        row = (
            f"| {method_label(s)} | {s.get('K') or '-'} | {format_value(s.get('bits_per_pixel'), '.1f')} | "
            f"{format_value(s.get('bytes_per_agent_frame'), '.0f')} | {ap_cells(s)} |"
        )
        if split:
            row += f" {format_value(s.get('ap50_ego_visible'), '.3f')} | {format_value(s.get('ap50_collab_only'), '.3f')} |"
        lines.append(row + f" {'-' if ratio is None else f'{ratio:.0f}x'} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    """``revqom-compare``; user errors end in one line (exit 2)."""
    return run_tool("revqom-compare", compare_main, argv)


def compare_main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("model_dirs", nargs="+", help="model dirs evaluated by revqom-infer, or summary files")
    parser.add_argument("--tag", default="", help="read eval_summary_<tag>.json in each dir (revqom-infer --tag)")
    parser.add_argument("--out", default="results/compare")
    args = parser.parse_args(argv)
    summaries = load_summaries(args.model_dirs, args.tag)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    table = markdown_table(summaries)
    (out / "compare.md").write_text(table)
    rate_accuracy_plot(summaries, out / "rate_accuracy.png")
    print(table)
    print(f"wrote {out / 'compare.md'} and {out / 'rate_accuracy.png'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
