"""Shared helpers of the paper reproductions: the Reproduction type, CSV files, statistics, progress."""

from __future__ import annotations

import csv
import math
import sys
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from rdverify.core.io import ensure_dir


@dataclass(frozen=True)
class Reproduction:
    """What one reproduction produced: its numbers (JSON-able), a text summary and the files written."""

    name: str
    data: dict[str, Any]
    text: str
    files: tuple[Path, ...]


def output_dir(out: str | Path) -> Path:
    """Create ``out`` (with parents) and return it; an existing non-directory is bad input."""
    return ensure_dir(out, "--out")


def write_csv(path: Path, header: Sequence[str], rows: Iterable[Sequence[Any]]) -> Path:
    """Write a CSV with full-precision floats (repr), ``inf`` for infinity."""
    with open(path, "w", newline="", encoding="utf-8") as fh:
        writer = csv.writer(fh)
        writer.writerow(header)
        for row in rows:
            writer.writerow([_cell(v) for v in row])
    return path


def _cell(value: Any) -> Any:
    if isinstance(value, float | np.floating):
        f = float(value)
        if math.isinf(f):
            return "inf" if f > 0 else "-inf"
        return repr(f)
    if isinstance(value, np.integer):
        return int(value)
    return value


def mean_stderr(values: Sequence[float]) -> tuple[float, float]:
    """Mean and standard error (sample std / √n); the error is NaN for fewer than two values."""
    x = np.asarray(values, dtype=float)
    if x.size == 0:
        return math.nan, math.nan
    if x.size == 1:
        return float(x[0]), math.nan
    return float(x.mean()), float(x.std(ddof=1) / math.sqrt(x.size))


def progress(total: int, label: str, enabled: bool = True) -> Callable[[], None]:
    """A minimal progress bar on stderr (only when stderr is a terminal); call the result once per step."""
    show = enabled and total > 0 and sys.stderr.isatty()
    done = 0
    width = 30

    def tick() -> None:
        nonlocal done
        done += 1
        if not show:
            return
        filled = int(width * done / total)
        sys.stderr.write(f"\r{label} [{'#' * filled}{'.' * (width - filled)}] {done}/{total}")
        if done >= total:
            sys.stderr.write("\n")
        sys.stderr.flush()

    return tick


def fmt(x: float, digits: int = 4) -> str:
    """``x`` with ``digits`` decimals; ±∞ and nan spelled out."""
    if math.isinf(x):
        return "∞" if x > 0 else "-∞"
    if math.isnan(x):
        return "nan"
    return f"{x:.{digits}f}"
