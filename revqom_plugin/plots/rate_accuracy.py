"""Rate-accuracy plots: AP against measured bytes per agent and frame."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from .style import headless_pyplot, save_figure


def rate_accuracy_plot(summaries: list[dict[str, Any]], path: Path) -> None:
    """AP@0.3 and AP@0.5 against bytes per agent and frame (log scale)."""
    plt = headless_pyplot()

    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    points = [s for s in summaries if s.get("bytes_per_agent_frame")]
    for key, marker in (("ap30", "o"), ("ap50", "s")):
        xs = [s["bytes_per_agent_frame"] for s in points]
        ys = [s[key] for s in points]
        ax.scatter(xs, ys, marker=marker, label=f"AP@{key[2]}.{key[3]}")
    for s in points:
        ax.annotate(str(s.get("K") or s["method"])[:24], (s["bytes_per_agent_frame"], s["ap50"]),
                    textcoords="offset points", xytext=(4, -10), fontsize=7)
    for s in summaries:
        if not s.get("bytes_per_agent_frame"):
            ax.axhline(s["ap50"], linestyle="--", linewidth=0.8, color="grey")
            ax.annotate(f"{s['method']} (0 bytes)", (ax.get_xlim()[0], s["ap50"]), fontsize=7)
    if points:
        ax.set_xscale("log")
    ax.set_xlabel("bytes per agent and frame (measured)")
    ax.set_ylabel("average precision")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    save_figure(fig, path)
