"""``rdverify replay REPORT``: re-run a failure report on every backend and triage it."""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING

from rdverify.cli.output import add_implementation_options

if TYPE_CHECKING:
    from rdverify.suite.property import Outcome


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add the ``replay`` subcommand to ``sub``."""
    p = sub.add_parser(
        "replay",
        help="re-run a failure report on every backend, and at tight accuracy: "
        "reproduces / backend-specific / numerical",
    )
    p.add_argument("report", help="a failure report (reports/failures/<property>-<hash>.json)")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    add_implementation_options(p)
    p.set_defaults(func=run)


def _cell(o: Outcome) -> str:
    from rdverify.suite.property import Verdict

    if o.verdict in (Verdict.PASS, Verdict.VIOLATION):
        return f"{o.verdict} (margin {o.margin:.3g})"
    return o.verdict + (f": {o.message[:50]}" if o.message else "")


def run(args: argparse.Namespace) -> int:
    """Replay a report on every pipeline at both accuracies; 1 if the failure reproduces."""
    from rdverify.campaign.replay import replay
    from rdverify.campaign.reports import read_report
    from rdverify.cli.output import activate_implementation, format_table, parse_float, print_json
    from rdverify.core.errors import InvalidInput

    report = read_report(args.report)
    recorded = report.data.get("implementation")
    if args.impl or args.impl_cmd:
        activate_implementation(args)
    elif isinstance(recorded, dict):  # re-run the implementation the report names
        from rdverify.suite.subject import activate_recorded

        activate_recorded(recorded, parse_float(args.impl_timeout, "--impl-timeout"))
    try:
        result = replay(report)
    except (KeyError, IndexError, TypeError, ValueError) as exc:
        if isinstance(exc, InvalidInput):
            raise
        raise InvalidInput(f"{report.path}: property '{report.property_id}' cannot be checked on the "
                           f"stored instance ({type(exc).__name__}: {exc})") from None
    if args.json:
        print_json(result.to_dict())
        return result.exit_status
    prop = result.prop
    tight = {o.pipeline: o for o in result.tight}
    rows = [[o.pipeline, _cell(o), _cell(tight[o.pipeline])] for o in result.original]
    print(f"report {report.path}")
    print(f"property {prop.id} — {prop.claim} ({prop.kind}): {prop.statement}")
    print(format_table(["pipeline", f"accuracy {report.accuracy.eps:g}",
                        f"accuracy {result.tight_accuracy.eps:g}"], rows))
    print(f"verdict: {result.verdict} — {result.message}")
    return result.exit_status
