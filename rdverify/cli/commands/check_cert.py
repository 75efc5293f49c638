"""``rdverify check-cert CERT``: re-verify a certificate from its own data, exactly."""

from __future__ import annotations

import argparse
import sys


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add the ``check-cert`` subcommand to ``sub``."""
    p = sub.add_parser(
        "check-cert",
        help="re-verify a certificate with exact arithmetic only (no solver, no float); exit 1 if rejected",
    )
    p.add_argument("certificate", help="a certificate written by `rdverify certify --out`")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """0: the certificate proves its verdict; 1: rejected (one line says why); 2: not readable."""
    from rdverify.cli.output import print_json
    from rdverify.core.io import read_json
    from rdverify.exact.check import Rejected, check_certificate
    from rdverify.exact.rational import decimal, text

    data = read_json(args.certificate)
    try:
        result = check_certificate(data)
    except Rejected as exc:
        if args.json:
            print_json({"valid": False, "reason": str(exc)})
        sys.stderr.write(f"rdverify: certificate rejected: {exc}\n")
        return 1
    margin = result["margin"]
    if args.json:
        print_json(
            {
                "valid": True,
                "verdict": result["verdict"],
                "reason": result["reason"],
                "margin": None if margin is None else text(margin),
                "margin_decimal": None if margin is None else decimal(margin),
            }
        )
        return 0
    line = f"certificate verified: {result['verdict']}"
    if margin is not None:
        line += f" (exact margin ≈ {decimal(margin)})"
    if result["reason"]:
        line += f" — {result['reason']}"
    print(line)
    return 0
