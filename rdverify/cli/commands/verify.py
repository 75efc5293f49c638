"""``rdverify verify``: the main job — every property within a bounded time, a table and a summary."""

from __future__ import annotations

import argparse
import contextlib
from collections.abc import Iterator

from rdverify.cli.output import AUTO, add_implementation_options, add_pipeline_option

AUTO_PRIMARY = "active-set"
"""``--pipeline auto`` for verify and hunt: the fastest checked pipeline on the suite's small MDPs."""


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add the ``verify`` subcommand to ``sub``."""
    p = sub.add_parser("verify", help="run every property within a time budget (the main job); "
                       "exit 0 iff every claim holds and every canary is refuted")
    p.add_argument("--time", default=None, metavar="SECONDS",
                   help="wall-clock budget in seconds, divided across the properties (default 160)")
    p.add_argument("--property", action="extend", nargs="+", metavar="ID", dest="properties",
                   help="only these properties (default: all)")
    p.add_argument("--reports-dir", default="reports", metavar="DIR",
                   help="failure reports and summary.json/.md go here (default reports/)")
    p.add_argument("--workers", default=None, metavar="N", help="worker processes (default: the cores)")
    add_primary_option(p)
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    add_implementation_options(p)
    p.set_defaults(func=run)


def add_primary_option(p: argparse.ArgumentParser) -> None:
    """``--pipeline``: the primary pipeline of the properties (verify and hunt)."""
    add_pipeline_option(p, f"the primary pipeline: every property runs on it first, the differential "
                        f"ones compare the others with it; auto (default) = {AUTO_PRIMARY}. Every "
                        "checked pipeline still runs, as without it")


@contextlib.contextmanager
def primary(name: str) -> Iterator[str]:
    """The primary pipeline ``--pipeline`` names (auto: AUTO_PRIMARY), this process's inside the
    block (the workers it forks inherit it, and their tasks name it too); the previous one after."""
    from rdverify.cli.output import check_pipeline
    from rdverify.suite.runner import set_primary

    chosen = AUTO_PRIMARY if check_pipeline(name, checked_only=True) == AUTO else name
    previous = set_primary(chosen)
    try:
        yield chosen
    finally:
        set_primary(previous)


def positive(text: str | None, what: str, integer: bool = False) -> float | None:
    """``text`` as a positive finite number (an integer if ``integer``), None for None."""
    from rdverify.cli.output import parse_float
    from rdverify.core.errors import InvalidInput

    if text is None:
        return None
    value = parse_float(text, what)
    if not value > 0 or value == float("inf") or (integer and value != int(value)):
        raise InvalidInput(f"{what} must be a positive {'integer' if integer else 'number'}, got '{text}'")
    return value


def run(args: argparse.Namespace) -> int:
    """Verify the chosen properties within ``--time``; print the summary; 0 iff it is OK."""
    from rdverify.campaign.verify import DEFAULT_BUDGET, select_properties, stderr_log, verify
    from rdverify.cli.output import activate_implementation, print_summary
    from rdverify.suite.property import Kind

    budget = positive(args.time, "--time") or DEFAULT_BUDGET
    workers = positive(args.workers, "--workers", integer=True)
    log = None if args.json else stderr_log
    with primary(args.pipeline) as pipeline:
        activate_implementation(args)
        props = select_properties(args.properties, tuple(Kind))
        if log is not None:
            log(f"primary pipeline {pipeline}")
        summary = verify(props, budget, args.reports_dir, int(workers) if workers else None,
                         log=log, primary=pipeline)
    return print_summary(summary, args.json, args.reports_dir)
