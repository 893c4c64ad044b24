"""Figures drawn from plain numbers and numpy arrays (matplotlib only; no torch, no OpenCOOD).

Used by the tools (``revqom-infer --save_vis`` ...) and the experiments alike.
"""

from .code_maps import code_colormap, code_share_percent, codebook_assignment_figure
from .detections import bev_detection_figure
from .rate_accuracy import rate_accuracy_plot
from .style import headless_pyplot, save_figure

__all__ = ["bev_detection_figure", "code_colormap", "code_share_percent", "codebook_assignment_figure",
           "headless_pyplot", "rate_accuracy_plot", "save_figure"]
