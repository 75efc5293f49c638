"""``rdverify reproduce``: regenerate the paper's Figures 1–4 and Table 1 as CSV + PNG files."""

from __future__ import annotations

import argparse
import sys
import time

from rdverify.cli.output import print_json
from rdverify.core.errors import InvalidInput

CHOICES = ("fig1", "fig2", "fig3", "fig4", "table1", "all")


def _int(text: str, what: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise InvalidInput(f"{what} must be an integer, got '{text}'") from None


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add the ``reproduce`` subcommand to ``sub``."""
    p = sub.add_parser("reproduce", help="regenerate the paper's figures and table (CSV + PNG)")
    p.add_argument("figure", choices=CHOICES, help="which experiment, or all of them")
    p.add_argument("--out", default="reports/paper", help="output directory (default reports/paper/)")
    p.add_argument("--runs", help="runs per data point: fig3 (default 100) and table1 (default 10)")
    p.add_argument("--seed", default="0", help="seed of fig3's perturbations (default 0)")
    p.add_argument("--json", action="store_true", help="print the numbers as JSON")
    p.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Regenerate the chosen figure(s) into ``--out``; print each summary or the JSON."""
    from rdverify.tools.reproduce import FIGURES, reproduce

    runs = None if args.runs is None else _int(args.runs, "--runs")
    seed = _int(args.seed, "--seed")
    names = FIGURES if args.figure == "all" else (args.figure,)
    results = {}
    texts = []
    for name in names:
        t0 = time.perf_counter()
        report = reproduce(name, args.out, runs=runs, seed=seed, show_progress=not args.no_progress)
        elapsed = time.perf_counter() - t0
        results[name] = dict(report.data, files=[str(f) for f in report.files], seconds=elapsed)
        files = ", ".join(str(f) for f in report.files)
        texts.append(f"{report.text}\n[{name}: {elapsed:.1f} s; wrote {files}]")
        if not args.json:
            print(texts[-1] + "\n")
            sys.stdout.flush()
    if args.json:
        print_json(results if args.figure == "all" else results[args.figure])
    return 0
