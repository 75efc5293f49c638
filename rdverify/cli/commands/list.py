"""``rdverify list``: every registered property with its id, claim, LaTeX label, kind, statement, module."""

from __future__ import annotations

import argparse

from rdverify.suite.property import KINDS


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("list", help="list every property (claims, differentials, canaries, conjectures)")
    p.add_argument("--kind", choices=KINDS, action="append", dest="kinds",
                   help="only properties of this kind (repeatable; default: all)")
    p.add_argument("--json", action="store_true", help="print the properties as a JSON list")
    p.set_defaults(func=run)


def rows(kinds: list[str] | None = None) -> list[dict]:
    """Property metadata (``Property.to_dict``), sorted by id, optionally of the given kinds only."""
    from rdverify.suite.property import all_properties

    return [p.to_dict() for p in all_properties().values() if not kinds or p.kind in kinds]


HEADERS = ["id", "kind", "claim", "label", "statement", "module"]


def table(props: list[dict]) -> str:
    """A left-aligned text table of the properties (the columns of ``HEADERS``)."""
    cells = [HEADERS] + [[str(p[h]) for h in HEADERS] for p in props]
    widths = [max(len(r[i]) for r in cells) for i in range(len(HEADERS))]
    lines = ["  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)).rstrip() for r in cells]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    from rdverify.cli.output import print_json

    props = rows(args.kinds)
    if args.json:
        print_json(props)
        return 0
    print(table(props))
    counts = {k: sum(p["kind"] == k for p in props) for k in KINDS}
    print(f"{len(props)} properties: " + ", ".join(f"{n} {k}" for k, n in counts.items() if n))
    return 0
