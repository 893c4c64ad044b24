"""Figures drawn from plain numbers and numpy arrays (matplotlib only; no torch, no OpenCOOD).

Used by the tools (``revqom-infer --save_vis`` ...) and the experiments alike. Each
figure has a ``draw_*`` function that returns the matplotlib figure (what the tests
inspect) and a ``*_figure`` / ``*_plot`` function that writes it as a PNG.
"""

from .code_maps import (DISTINCT_COLOURS, CodePalette, code_maps_figure, code_share_percent, codebook_assignment_figure,
                        draw_code_maps, draw_codebook_assignment)
from .detections import bev_detection_figure, draw_bev_detections
from .rate_accuracy import draw_rate_accuracy, legend_labels, point_label, rate_accuracy_plot
from .style import headless_pyplot, save_figure

__all__ = ["DISTINCT_COLOURS", "CodePalette", "bev_detection_figure", "code_maps_figure", "code_share_percent",
           "codebook_assignment_figure", "draw_bev_detections", "draw_code_maps", "draw_codebook_assignment",
           "draw_rate_accuracy", "headless_pyplot", "legend_labels", "point_label", "rate_accuracy_plot", "save_figure"]
