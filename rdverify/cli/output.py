"""Helpers shared by the CLI subcommands: parsing numbers and lists, printing results."""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

import numpy as np

from rdverify.core.errors import InvalidInput
from rdverify.core.io import format_table, jsonable


def parse_float(text: str, what: str) -> float:
    """``text`` as a float; InvalidInput naming ``what`` otherwise."""
    try:
        return float(text)
    except ValueError:
        raise InvalidInput(f"{what} must be a number, got '{text}'") from None


def parse_int_list(text: str, what: str) -> list[int]:
    """``"1, 0,1"`` → ``[1, 0, 1]``; InvalidInput naming ``what`` otherwise."""
    try:
        return [int(x) for x in text.replace(" ", "").split(",") if x != ""]
    except ValueError:
        raise InvalidInput(f"{what} must be a comma-separated list of integers, got '{text}'") from None


def print_json(data: Any) -> None:
    """Print ``data`` as indented JSON (numpy, ±inf and NaN made JSON-safe)."""
    json.dump(jsonable(data), sys.stdout, indent=1)
    sys.stdout.write("\n")


def policy_table(policy: np.ndarray, target: np.ndarray | None = None) -> str:
    """An (S, A) policy as a text table, one row per state, with π† beside it if given."""
    S, A = policy.shape
    headers = ["state"] + [f"a{a}" for a in range(A)] + (["π†"] if target is not None else [])
    rows = []
    for s in range(S):
        row = [s] + [f"{policy[s, a]:.4f}" for a in range(A)]
        if target is not None:
            row.append(int(target[s]))
        rows.append(row)
    return format_table(headers, rows)


def print_summary(summary: dict[str, Any], as_json: bool, reports_dir: str) -> int:
    """Print a verify/hunt summary (one JSON document with ``--json``); the exit status 0 or 1."""
    from rdverify.campaign.summary import summary_text

    if as_json:
        print_json(summary)
    else:
        print(summary_text(summary))
        print(f"summary written to {reports_dir}/summary.json and summary.md")
    return 0 if summary["ok"] else 1


def add_implementation_options(p: argparse.ArgumentParser) -> None:
    """``--impl``, ``--impl-cmd``, ``--impl-xfails``, ``--impl-timeout`` (docs/implementations.md)."""
    g = p.add_argument_group("checking an external implementation (docs/implementations.md)")
    g.add_argument("--impl", default=None, metavar="SPEC",
                   help="implementation under test: module:object, path/to/file.py:object, or an "
                   "entry point of the group rdverify.implementations")
    g.add_argument("--impl-cmd", default=None, metavar="COMMAND",
                   help="implementation under test as a process speaking JSON lines on stdin/stdout")
    g.add_argument("--impl-xfails", default=None, metavar="FILE",
                   help="property ids the implementation is expected to fail (one per line, # comments)")
    g.add_argument("--impl-timeout", default="30", metavar="SECONDS",
                   help="per-call time limit for the implementation (default 30)")


def activate_implementation(args: argparse.Namespace) -> None:
    """Put the implementation the options name under test (nothing if they name none)."""
    from rdverify.suite.subject import activate

    timeout = parse_float(args.impl_timeout, "--impl-timeout")
    activate(args.impl, args.impl_cmd, args.impl_xfails, timeout)
