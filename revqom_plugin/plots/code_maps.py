"""Code maps: which code each BEV pixel took, as the paper's codebook-assignment figure.

Colours follow usage, not the code number: the most used code of the maps shown is
light blue (usually the empty ground, as in the paper's figure), the next ones take
:data:`DISTINCT_COLOURS` (no two alike), and every code beyond them is one grey
("other codes"). A colour bar names the code behind each colour.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Sequence

import numpy as np

from .style import headless_pyplot, save_figure

#: colours for the most used codes, most used first: light blue, then well-separated hues
DISTINCT_COLOURS = (
    "#a6cee3", "#e31a1c", "#33a02c", "#ff7f00", "#6a3d9a", "#b15928", "#1f78b4", "#fb9a99",
    "#b2df8a", "#fdbf6f", "#cab2d6", "#ffff33", "#000000", "#17becf", "#bcbd22", "#e377c2",
)
OTHER_COLOUR = "#9e9e9e"


def code_share_percent(indices: np.ndarray, num_codes: int) -> np.ndarray:
    """Percentage of the pixels of a code map assigned to each code 0..K-1 (sums to 100)."""
    flat = np.asarray(indices).astype(np.int64).ravel()
    if flat.size == 0:
        raise ValueError("empty code map")
    if flat.min() < 0 or flat.max() >= num_codes:
        raise ValueError(f"code indices outside [0, {num_codes})")
    return 100.0 * np.bincount(flat, minlength=num_codes) / flat.size


class CodePalette:
    """Colours of the codes of some maps: the ``len(DISTINCT_COLOURS)`` most used codes
    (over all the maps given) get a colour each, every other code the grey ``OTHER_COLOUR``.

    Attributes:
        shown: the codes with a colour of their own, most used first.
        has_others: some pixel takes a code that is not in ``shown``.
    """

    def __init__(self, maps: Sequence[np.ndarray], num_codes: int) -> None:
        usage = sum(code_share_percent(m, num_codes) for m in maps)
        ranked = [int(k) for k in np.argsort(-usage, kind="stable") if usage[k] > 0]
        self.num_codes = num_codes
        self.shown = ranked[: len(DISTINCT_COLOURS)]
        self.has_others = len(ranked) > len(self.shown)
        self.slot = np.full(num_codes, len(self.shown), dtype=np.int64)  # code -> colour slot
        self.slot[self.shown] = np.arange(len(self.shown))

    def colormap(self) -> Any:
        """The discrete colormap of the slots: shown codes, then grey when there are others."""
        from matplotlib.colors import ListedColormap

        colours = list(DISTINCT_COLOURS[: len(self.shown)]) + ([OTHER_COLOUR] if self.has_others else [])
        return ListedColormap(colours, name=f"codes{self.num_codes}")

    def slots_of(self, indices: np.ndarray) -> np.ndarray:
        """[H, W] colour slots of an [H, W] code map."""
        return self.slot[np.asarray(indices).astype(np.int64)]

    def colour(self, code: int) -> str:
        slot = int(self.slot[code])
        return DISTINCT_COLOURS[slot] if slot < len(self.shown) else OTHER_COLOUR

    def tick_labels(self) -> list[str]:
        return [f"code {k}" for k in self.shown] + (["other codes"] if self.has_others else [])


def _draw_code_panel(ax: Any, codes: np.ndarray, palette: CodePalette, title: str,
                     extent: tuple[float, float, float, float] | None) -> Any:
    """One code map [H, W] on ``ax`` (row 0 at the bottom), axes in metres when ``extent``
    (x_min, x_max, y_min, y_max) is given, else in map pixels. Returns the image."""
    if codes.ndim != 2:
        raise ValueError(f"a code map must be [H, W], got shape {codes.shape}")
    cmap = palette.colormap()
    image = ax.imshow(palette.slots_of(codes), cmap=cmap, vmin=-0.5, vmax=cmap.N - 0.5, interpolation="nearest",
                      origin="lower", extent=extent)
    ax.set_title(title, fontsize=9)
    ax.set_xlabel("x (m, ego frame)" if extent else "x (map pixels)")
    ax.set_ylabel("y (m)" if extent else "y (map pixels)")
    return image


def _code_colourbar(fig: Any, image: Any, axes: list[Any], palette: CodePalette) -> None:
    """A colour bar beside ``axes`` naming the code of each colour of ``palette``."""
    bar = fig.colorbar(image, ax=axes, ticks=range(image.get_cmap().N), fraction=0.05, pad=0.02)
    bar.ax.set_yticklabels(palette.tick_labels(), fontsize=7)
    bar.set_label("code (colours by usage)", fontsize=8)


def draw_codebook_assignment(indices_vehicle: np.ndarray, indices_rsu: np.ndarray, num_codes: int,
                             labels: tuple[str, str] = ("Vehicle", "RSU"), max_legend: int = 8,
                             extent: tuple[float, float, float, float] | None = None) -> Any:
    """Two stage-1 code maps [H, W] side by side in one palette, each code's share of the
    pixels (%) in each panel's legend, one colour bar. Returns the figure."""
    plt = headless_pyplot()
    from matplotlib.patches import Patch

    maps = [np.asarray(indices_vehicle), np.asarray(indices_rsu)]
    palette = CodePalette(maps, num_codes)
    fig, axes = plt.subplots(1, 2, figsize=(13, 6.4), layout="constrained")
    for ax, codes, label in zip(axes, maps, labels):
        usage = code_share_percent(codes, num_codes)
        image = _draw_code_panel(ax, codes, palette, f"{label}: stage-1 codes ({int((usage > 0).sum())} of "
                                 f"{num_codes} used)", extent)
        top = [k for k in np.argsort(-usage, kind="stable") if usage[k] > 0][:max_legend]
        handles = [Patch(color=palette.colour(int(k)), label=f"code {k}: {usage[k]:.1f}%") for k in top]
        rest = 100.0 - sum(usage[k] for k in top)
        if rest > 1e-9:
            handles.append(Patch(facecolor="white", edgecolor="0.5", label=f"all others: {rest:.1f}%"))
        ax.legend(handles=handles, loc="upper center", bbox_to_anchor=(0.5, -0.12), ncol=3, fontsize=8,
                  frameon=False, title="share of the map's pixels", title_fontsize=8)
    _code_colourbar(fig, image, list(axes), palette)
    fig.suptitle(f"Codebook assignment, stage 1 (K={num_codes})")
    return fig


def codebook_assignment_figure(indices_vehicle: np.ndarray, indices_rsu: np.ndarray, num_codes: int, path: Path,
                               labels: tuple[str, str] = ("Vehicle", "RSU"), max_legend: int = 8,
                               extent: tuple[float, float, float, float] | None = None) -> Path:
    """:func:`draw_codebook_assignment` written to ``path`` (PNG)."""
    return save_figure(draw_codebook_assignment(indices_vehicle, indices_rsu, num_codes, labels, max_legend, extent),
                       path, tight=False)


def draw_code_maps(indices: np.ndarray, agent_labels: Sequence[str], num_codes: int, title: str = "",
                   extent: tuple[float, float, float, float] | None = None) -> Any:
    """Every agent's code maps, one row per agent and one column per RVQ stage, from
    ``indices`` [A, n_q, H, W]; one palette and colour bar per stage. Returns the figure."""
    plt = headless_pyplot()
    codes = np.asarray(indices)
    if codes.ndim != 4 or codes.shape[0] != len(agent_labels):
        raise ValueError(f"indices must be [A, n_q, H, W] with A = {len(agent_labels)} agents, got {codes.shape}")
    agents, stages = codes.shape[:2]
    fig, axes = plt.subplots(agents, stages, figsize=(4.8 * stages + 1.0, 4.0 * agents), squeeze=False,
                             layout="constrained")
    for stage in range(stages):
        palette = CodePalette([codes[a, stage] for a in range(agents)], num_codes)
        for agent in range(agents):
            image = _draw_code_panel(axes[agent][stage], codes[agent, stage], palette,
                                     f"{agent_labels[agent]}, stage {stage + 1}", extent)
        _code_colourbar(fig, image, [axes[agent][stage] for agent in range(agents)], palette)
    fig.suptitle(title or f"RVQ code maps (K={num_codes}, {stages} stages)")
    return fig


def code_maps_figure(indices: np.ndarray, agent_labels: Sequence[str], num_codes: int, path: Path, title: str = "",
                     extent: tuple[float, float, float, float] | None = None) -> Path:
    """:func:`draw_code_maps` written to ``path`` (PNG)."""
    return save_figure(draw_code_maps(indices, agent_labels, num_codes, title, extent), path, tight=False)
