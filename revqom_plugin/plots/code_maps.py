"""Code maps: which code each BEV pixel took, as the paper's codebook-assignment figure."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .style import headless_pyplot, save_figure

LIGHT_BLUE = "#a6cee3"


def code_share_percent(indices: np.ndarray, num_codes: int) -> np.ndarray:
    """Percentage of the pixels of a code map assigned to each code 0..K-1 (sums to 100)."""
    flat = np.asarray(indices).astype(np.int64).ravel()
    if flat.size == 0:
        raise ValueError("empty code map")
    if flat.min() < 0 or flat.max() >= num_codes:
        raise ValueError(f"code indices outside [0, {num_codes})")
    return 100.0 * np.bincount(flat, minlength=num_codes) / flat.size


def code_colormap(num_codes: int):
    """A discrete colormap of ``num_codes`` colours, code 0 light blue."""
    import matplotlib.pyplot as plt
    from matplotlib.colors import ListedColormap, to_rgba

    base = plt.get_cmap("tab20").colors[2:] + plt.get_cmap("tab20b").colors + plt.get_cmap("tab20c").colors
    colours = [to_rgba(LIGHT_BLUE)]
    if num_codes - 1 <= len(base):
        colours += [to_rgba(c) for c in base[: num_codes - 1]]
    else:
        colours += [plt.get_cmap("hsv")(t) for t in np.linspace(0, 1, num_codes - 1, endpoint=False)]
    return ListedColormap(colours[:num_codes], name=f"codes{num_codes}")


def codebook_assignment_figure(indices_vehicle: np.ndarray, indices_rsu: np.ndarray,
                               num_codes: int, path: Path, labels: tuple[str, str] = ("Vehicle", "RSU"),
                               max_legend: int = 12) -> Path:
    """Two stage-1 code maps [H, W] side by side, per-code usage (%) in each panel's legend."""
    plt = headless_pyplot()
    from matplotlib.patches import Patch

    cmap = code_colormap(num_codes)
    fig, axes = plt.subplots(1, 2, figsize=(11, 5.2))
    for ax, indices, label in zip(axes, (indices_vehicle, indices_rsu), labels):
        codes = np.asarray(indices)
        if codes.ndim != 2:
            raise ValueError(f"a code map must be [H, W], got shape {codes.shape}")
        usage = code_share_percent(codes, num_codes)
        ax.imshow(codes, cmap=cmap, vmin=-0.5, vmax=num_codes - 0.5, interpolation="nearest", origin="lower")
        ax.set_title(f"{label}: stage-1 codes ({int((usage > 0).sum())} of {num_codes} used)")
        ax.set_xticks([])
        ax.set_yticks([])
        top = [k for k in np.argsort(-usage, kind="stable") if usage[k] > 0][:max_legend]
        handles = [Patch(color=cmap(k), label=f"code {k}: {usage[k]:.1f}%") for k in top]
        rest = 100.0 - sum(usage[k] for k in top)
        if rest > 1e-9:
            handles.append(Patch(color="white", label=f"others: {rest:.1f}%"))
        ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.0, 1.0), fontsize=8, frameon=False)
    fig.suptitle(f"Codebook assignment (K={num_codes})")
    return save_figure(fig, path)
