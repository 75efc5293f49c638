"""``rdverify hunt``: hunt for counterexamples for a while, over worker processes or a Dask cluster.

Exit status: 0 no counterexample to a claim; 1 a claim or differential got one (or a worker
raised); 4 an infrastructure failure that could not be recovered (a slice lost to dead workers
twice, the scheduler gone) and no check failed; 2 bad input.
"""

from __future__ import annotations

import argparse

from rdverify.cli.commands.verify import add_primary_option
from rdverify.cli.output import add_implementation_options

INFRASTRUCTURE_FAILURE = 4
"""Exit status of a hunt the infrastructure failed (no check failed, but the run is incomplete)."""


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add the ``hunt`` subcommand to ``sub``."""
    p = sub.add_parser("hunt", help="hunt for counterexamples (hunt profile, worker processes, "
                       "shared example database); Ctrl-C stops cleanly")
    p.add_argument("--time", default="10m", metavar="DURATION",
                   help="how long, e.g. 60, 90s, 10m, 1h30m (default 10m)")
    p.add_argument("--property", action="extend", nargs="+", metavar="ID", dest="properties",
                   help="only these properties (default: every claim and conjecture)")
    where = p.add_mutually_exclusive_group()
    where.add_argument("--workers", default=None, metavar="N",
                       help="forked worker processes on this machine (default: the cores)")
    where.add_argument("--cluster", default=None, metavar="ADDRESS",
                       help="run the slices on Dask: local:N (a LocalCluster of N processes) or a "
                       "scheduler, tcp://HOST:8786 (needs rdverify[cluster]; docs/scaling.md)")
    p.add_argument("--database", default=None, metavar="DIR|URL",
                   help="Hypothesis example database: a directory (default <reports-dir>/hunt-db) or "
                   "redis://HOST:PORT/N (needs rdverify[redis])")
    p.add_argument("--reports-dir", default="reports", metavar="DIR",
                   help="failure reports and summary.json/.md go here (default reports/)")
    add_primary_option(p)
    p.add_argument("--json", action="store_true", help="print the final summary as JSON")
    add_implementation_options(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Hunt the chosen properties for ``--time``; print the summary; 1 if a claim was refuted,
    4 (:data:`INFRASTRUCTURE_FAILURE`) if the infrastructure failed and nothing else did."""
    import sys

    from rdverify.campaign.cluster import parse_address
    from rdverify.campaign.hunt import hunt, parse_duration
    from rdverify.campaign.summary import checks_ok
    from rdverify.campaign.verify import select_properties
    from rdverify.cli.commands.verify import positive, primary
    from rdverify.cli.output import activate_implementation, print_summary
    from rdverify.suite.property import Kind

    duration = parse_duration(args.time)
    workers = positive(args.workers, "--workers", integer=True)
    if args.cluster is not None:
        parse_address(args.cluster)  # bad input is reported before anything starts
    out = sys.stderr if args.json else sys.stdout
    with primary(args.pipeline) as pipeline:
        activate_implementation(args)
        props = select_properties(args.properties, (Kind.CLAIM, Kind.CONJECTURE))
        if not args.json:
            out.write(f"primary pipeline {pipeline}\n")
        summary = hunt(props, duration, int(workers) if workers else None, args.database,
                       args.reports_dir, out=out, primary=pipeline, cluster=args.cluster)
    status = print_summary(summary, args.json, args.reports_dir)
    return INFRASTRUCTURE_FAILURE if status and checks_ok(summary) else status
