"""Rate-accuracy plots: AP against the measured bytes each agent sends per frame."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from .style import headless_pyplot, save_figure

#: AP keys of an evaluation summary -> axis title
AP_KEYS = {"ap30": "AP@0.3", "ap50": "AP@0.5", "ap70": "AP@0.7"}

#: line styles of the 0-bytes levels (no collaboration, a method that sends nothing), in turn
SILENT_STYLES: tuple[Any, ...] = ("--", ":", "-.", (0, (6, 2, 1, 2, 1, 2)))  # the last: dash-dot-dot

#: codec of a summary -> (family shown in the legend, marker)
FAMILIES = {
    "revqom": ("ReVQom", "o"),
    "where2comm": ("Where2comm", "s"),
    "autoencoder": ("OpenCOOD autoencoder", "^"),
    "raw": ("raw features", "D"),
}


def point_label(summary: dict[str, Any]) -> str:
    """How one evaluated model is named in the legend: its family and the knob that sets its rate."""
    codec = summary.get("codec")
    family = FAMILIES.get(codec, (summary.get("method", "?"), "x"))[0]
    if codec == "revqom":
        link = summary.get("link") or {}
        stages = link.get("num_stages") or summary.get("n_q")
        budget = f", {link['max_bytes']} B budget" if link.get("max_bytes") is not None else ""
        return f"{family} K={summary.get('K')}, n_q={stages}{budget}"
    if codec == "where2comm" and summary.get("comm_thre") is not None:
        return f"{family} threshold {summary['comm_thre']:g}"
    if codec == "autoencoder" and summary.get("compression_N"):
        return f"{family} C/{summary['compression_N']}"
    return family if codec in FAMILIES else str(summary.get("method", "?"))


def legend_labels(summaries: list[dict[str, Any]]) -> list[str]:
    """:func:`point_label` of each summary; where two summaries share one, and for every
    member of a named ``family``, the ``method`` (or the evaluation ``tag``) follows in
    brackets, so every legend entry names one point."""
    labels = [point_label(s) for s in summaries]
    shared = {label for label in labels if labels.count(label) > 1}
    return [f"{label} [{s.get('method') or s.get('tag') or i}]" if label in shared or s.get("family") else label
            for i, (label, s) in enumerate(zip(labels, summaries))]


def draw_rate_accuracy(summaries: list[dict[str, Any]], keys: tuple[str, ...] = ("ap50", "ap70"),
                       title: str = "") -> Any:
    """A figure with one panel per AP key: every summary with bytes > 0 is a point at its
    measured bytes per agent and frame (log axis), the points of one family (the summary's
    ``family``, else its codec; tab10 colours, then their lighter tones) joined in order of
    bytes, with an error bar where the summary
    has ``<key>_std`` (a mean over seeds); a summary with 0 bytes (no collaboration) is a
    level (dashed, then dotted ...) named in the legend, its value written inside the panel at
    the end where no point sits just above it. Returns the matplotlib figure."""
    plt = headless_pyplot()
    fig, axes = plt.subplots(1, len(keys), figsize=(6.0 * len(keys), 4.6), squeeze=False)
    sending = [s for s in summaries if s.get("bytes_per_agent_frame")]
    silent = [s for s in summaries if not s.get("bytes_per_agent_frame")]
    labels = {id(s): label for s, label in zip(sending, legend_labels(sending))}
    families: dict[str, list[dict[str, Any]]] = {}
    for s in sending:
        families.setdefault(str(s.get("family") or s.get("codec")), []).append(s)
    light = plt.get_cmap("tab20").colors[1::2]  # the lighter tone of each tab10 colour
    colours = plt.get_cmap("tab10").colors + light
    for ax, key in zip(axes[0], keys):
        for i, members in enumerate(families.values()):
            members = sorted(members, key=lambda s: s["bytes_per_agent_frame"])
            marker = FAMILIES.get(str(members[0].get("codec")), ("", "x"))[1]
            colour = colours[i % len(colours)]
            xs = [s["bytes_per_agent_frame"] for s in members]
            ys = [s.get(key) for s in members]
            if len(members) > 1:
                ax.plot(xs, ys, color=colour, linewidth=1.0, alpha=0.6)
            for s, x, y, shade in zip(members, xs, ys, _shades(len(members))):
                ax.scatter([x], [y], marker=marker, color=colour, alpha=shade, edgecolors="black", linewidths=0.5,
                           s=46, zorder=3, label=labels[id(s)])
                if s.get(f"{key}_std") is not None:
                    ax.errorbar([x], [y], yerr=[s[f"{key}_std"]], fmt="none", ecolor=colour, capsize=3, zorder=2)
        ax.set_xscale("log")
        ax.set_ylim(bottom=0.0)
        for s, style in zip(silent, SILENT_STYLES * len(silent)):
            level = s.get(key)
            if level is None:
                continue
            ax.axhline(level, linestyle=style, linewidth=1.0, color="0.3",
                       label=f"{_level_label(s)} (0 bytes)")
            side = _free_side(ax, [(p["bytes_per_agent_frame"], p.get(key)) for p in sending], level)
            ax.text(0.01 if side == "left" else 0.99, level, f"{level:.3f}", transform=ax.get_yaxis_transform(),
                    ha=side, va="bottom", fontsize=8, color="0.2")
        ax.set_xlabel("bytes sent per agent and frame (measured messages, log scale)")
        ax.set_ylabel(f"{AP_KEYS.get(key, key)} (test split)")
        ax.grid(True, which="both", alpha=0.3)
        ax.set_title(AP_KEYS.get(key, key))
    handles, names = axes[0][0].get_legend_handles_labels()
    if handles:  # under the panels, where long names fit (save_figure crops to what is drawn)
        fig.legend(handles, names, loc="upper center", bbox_to_anchor=(0.5, 0.0), ncol=2, fontsize=8,
                   frameon=False)
    if title:
        fig.suptitle(title)
    return fig


def _level_label(summary: dict[str, Any]) -> str:
    """A 0-bytes level's name: its method (no collaboration runs the raw codec), or Where2comm's
    threshold that selected nothing (and its named ``family``)."""
    if summary.get("codec") == "where2comm":
        return point_label(summary) + (f" [{summary['family']}]" if summary.get("family") else "")
    return str(summary.get("method", "no collaboration"))


def _free_side(ax: Any, points: list[tuple[float, Any]], level: float) -> str:
    """"left" or "right": the end of the panel (its outer sixth of the bytes axis) with fewer
    of ``points`` (bytes, AP) just above ``level`` (within a tenth of the AP axis), where the
    level's value is written."""
    low, high = ax.get_ylim()
    band = 0.1 * (high - low)
    x_low, x_high = (math.log10(v) for v in ax.get_xlim())
    edge = (x_high - x_low) / 6
    near = [math.log10(x) for x, y in points if y is not None and level - 0.2 * band <= y <= level + band]
    left, right = sum(x < x_low + edge for x in near), sum(x > x_high - edge for x in near)
    return "left" if left < right else "right"


def _shades(count: int) -> list[float]:
    """Opacities from light to full for ``count`` points of one family (low to high bytes)."""
    if count == 1:
        return [1.0]
    return [0.45 + 0.55 * i / (count - 1) for i in range(count)]


def rate_accuracy_plot(summaries: list[dict[str, Any]], path: Path, keys: tuple[str, ...] = ("ap50", "ap70"),
                       title: str = "") -> Path:
    """:func:`draw_rate_accuracy` written to ``path`` (PNG)."""
    return save_figure(draw_rate_accuracy(summaries, keys, title), path, tight=False)
