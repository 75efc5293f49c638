"""Reproductions of the paper's experiments (Section 6, Appendix A/B): Figures 1–4 and Table 1.

Each module (``fig1`` … ``table1``) has ``run(out, runs, seed, show_progress) -> Reproduction``
which computes the numbers, writes a CSV and a PNG into ``out`` and returns them.
Figures are drawn with matplotlib's Agg canvas only.
"""

from __future__ import annotations

from importlib import import_module
from pathlib import Path

from rdverify.core.errors import InvalidInput
from rdverify.tools.reproduce._util import Reproduction, output_dir

FIGURES: tuple[str, ...] = ("fig1", "fig2", "fig3", "fig4", "table1")
DEFAULT_OUT = Path("reports/paper")


def reproduce(name: str, out: str | Path = DEFAULT_OUT, runs: int | None = None, seed: int = 0,
              show_progress: bool = True) -> Reproduction:
    """Run one reproduction; ``runs`` (default per figure: fig3 100, table1 10) and ``seed`` where used."""
    if name not in FIGURES:
        raise InvalidInput(f"unknown figure '{name}' (choose from {', '.join(FIGURES)}, all)")
    if runs is not None and (isinstance(runs, bool) or int(runs) != runs or runs < 1):
        raise InvalidInput(f"runs must be a positive integer, got {runs}")
    if isinstance(seed, bool) or int(seed) != seed or seed < 0:
        raise InvalidInput(f"seed must be a non-negative integer, got {seed}")
    module = import_module(f"rdverify.tools.reproduce.{name}")
    return module.run(output_dir(out), runs=runs, seed=int(seed), show_progress=show_progress)


__all__ = ["DEFAULT_OUT", "FIGURES", "Reproduction", "reproduce"]
