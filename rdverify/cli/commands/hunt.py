"""``rdverify hunt``: hunt for counterexamples for a while, over worker processes."""

from __future__ import annotations

import argparse

from rdverify.cli.commands.verify import add_primary_option
from rdverify.cli.output import add_implementation_options


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add the ``hunt`` subcommand to ``sub``."""
    p = sub.add_parser("hunt", help="hunt for counterexamples (hunt profile, worker processes, "
                       "shared example database); Ctrl-C stops cleanly")
    p.add_argument("--time", default="10m", metavar="DURATION",
                   help="how long, e.g. 60, 90s, 10m, 1h30m (default 10m)")
    p.add_argument("--property", action="extend", nargs="+", metavar="ID", dest="properties",
                   help="only these properties (default: every claim and conjecture)")
    p.add_argument("--workers", default=None, metavar="N", help="worker processes (default: the cores)")
    p.add_argument("--database", default=None, metavar="DIR",
                   help="Hypothesis example database directory (default <reports-dir>/hunt-db)")
    p.add_argument("--reports-dir", default="reports", metavar="DIR",
                   help="failure reports and summary.json/.md go here (default reports/)")
    add_primary_option(p)
    p.add_argument("--json", action="store_true", help="print the final summary as JSON")
    add_implementation_options(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Hunt the chosen properties for ``--time``; print the summary; 1 if a claim was refuted."""
    import sys

    from rdverify.campaign.hunt import hunt, parse_duration
    from rdverify.campaign.verify import select_properties
    from rdverify.cli.commands.verify import positive, primary
    from rdverify.cli.output import activate_implementation, print_summary
    from rdverify.suite.property import Kind

    duration = parse_duration(args.time)
    workers = positive(args.workers, "--workers", integer=True)
    out = sys.stderr if args.json else sys.stdout
    with primary(args.pipeline) as pipeline:
        activate_implementation(args)
        props = select_properties(args.properties, (Kind.CLAIM, Kind.CONJECTURE))
        if not args.json:
            out.write(f"primary pipeline {pipeline}\n")
        summary = hunt(props, duration, int(workers) if workers else None, args.database,
                       args.reports_dir, out=out, primary=pipeline)
    return print_summary(summary, args.json, args.reports_dir)
