"""Matplotlib helpers for the paper's figures: Agg only, no global pyplot state."""

from __future__ import annotations

from pathlib import Path

from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.text import Text

DPI = 110
MATHTEXT = {"ρ̄": r"$\bar{\rho}$", "ρ̂": r"$\hat{\rho}$", "R̄": r"$\bar{R}$", "R̂": r"$\hat{R}$"}
"""Combining accents render poorly in the default font; mathtext draws them properly."""


def new_figure(width: float, height: float) -> Figure:
    """A figure drawn by the Agg canvas (never a GUI backend)."""
    fig = Figure(figsize=(width, height), layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def save(fig: Figure, path: Path) -> Path:
    """Write ``fig`` as a PNG at DPI, with accented symbols (ρ̄, R̂ …) turned into mathtext."""
    for text in fig.findobj(Text):
        label = text.get_text()
        if "$" not in label and any(k in label for k in MATHTEXT):
            for plain, math in MATHTEXT.items():
                label = label.replace(plain, math)
            text.set_text(label)
    fig.savefig(path, dpi=DPI)
    return path


def inf_label(x: float) -> str:
    """An axis label for ``x``: ``∞`` for infinity, else ``{x:g}``."""
    return "∞" if x == float("inf") else f"{x:g}"
