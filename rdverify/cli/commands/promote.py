"""``rdverify promote REPORT``: copy a failure report's instance into the regression corpus."""

from __future__ import annotations

import argparse


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add the ``promote`` subcommand to ``sub``."""
    p = sub.add_parser("promote", help="add a failure report's instance to reports/regressions/ "
                       "(replayed by every pytest run)")
    p.add_argument("report", help="a failure report (reports/failures/<property>-<hash>.json)")
    p.add_argument("--regressions-dir", help="corpus directory (default: the repository's "
                   "reports/regressions/)")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Promote a report into the regression corpus; print where it went."""
    from rdverify.campaign.regressions import load_regression, promote
    from rdverify.cli.output import print_json

    out = promote(args.report, args.regressions_dir)
    reg = load_regression(out)
    expect = reg.data["expect"]
    if args.json:
        print_json({"regression": str(out), "property": reg.property_id, "expect": expect})
        return 0
    what = "must still be refuted" if expect == "refuted" else "must hold"
    print(f"promoted to {out} ({reg.property_id}: {what} in every pytest run)")
    return 0
