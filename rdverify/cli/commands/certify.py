"""``rdverify certify REPORT``: prove or dismiss a failure report in exact rational arithmetic."""

from __future__ import annotations

import argparse


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add the ``certify`` subcommand to ``sub``."""
    p = sub.add_parser(
        "certify",
        help="certify a failure report exactly: certified counterexample / not a counterexample / "
        "not certified (docs/certificates.md)",
    )
    p.add_argument("report", help="a failure report (reports/failures/<property>-<hash>.json)")
    p.add_argument("--out", metavar="CERT", help='write the certificate (JSON, rationals as "p/q")')
    p.add_argument(
        "--pipeline", help="take the float hints from this pipeline (default: the first violating)"
    )
    p.add_argument("--json", action="store_true", help="print the certificate as JSON")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Certify; exit 0 whatever the verdict (2 on bad input)."""
    from rdverify.cli.output import print_json
    from rdverify.exact.certificate import certify_file, write_certificate

    cert = certify_file(args.report, args.pipeline)
    if args.out:
        write_certificate(args.out, cert)
    if args.json:
        print_json(cert)
        return 0
    prop = cert["property"]
    print(f"report {args.report}")
    print(f"property {prop['id']} — {prop['claim']} ({prop['kind']}): {prop['statement']}")
    inst = cert["instance"]
    print(
        f"exact instance: S = {inst['states']}, A = {inst['actions']}, "
        f"{len(inst['renormalised'])} distribution(s) renormalised exactly"
    )
    for c in cert["checks"]:
        value = c["value"]
        shown = "precondition fails" if not c["met"] else _short(value)
        print(f"  {c['name']}: {shown}")
    margin = cert["margin"]
    line = f"verdict: {cert['verdict']}"
    if margin["fraction"] is not None:
        line += f" (exact margin {_short(margin['fraction'])} ≈ {margin['decimal']})"
    if cert.get("reason"):
        line += f" — {cert['reason']}"
    print(line)
    if args.out:
        print(f"certificate: {args.out} (check it with `rdverify check-cert {args.out}`)")
    return 0


def _short(fraction: str, limit: int = 60) -> str:
    """A fraction for the terminal: in full when short, else its digit counts."""
    if len(fraction) <= limit:
        return fraction
    num, _, den = fraction.partition("/")
    return f"<{len(num.lstrip('-'))}-digit>/<{len(den)}-digit>{' (negative)' if num.startswith('-') else ''}"
