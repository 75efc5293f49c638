"""``rdverify list``: every registered property with its id, claim, LaTeX label, kind, statement, module.

``--markdown`` prints the same registry as a Markdown document: the committed ``docs/claims.md``
is its output (``rdverify list --markdown > docs/claims.md``; a test keeps the two equal).
"""

from __future__ import annotations

import argparse

from rdverify.suite.property import KINDS


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("list", help="list every property (claims, differentials, canaries, conjectures)")
    p.add_argument("--kind", choices=KINDS, action="append", dest="kinds",
                   help="only properties of this kind (repeatable; default: all)")
    fmt = p.add_mutually_exclusive_group()
    fmt.add_argument("--json", action="store_true", help="print the properties as a JSON list")
    fmt.add_argument("--markdown", action="store_true",
                     help="print a Markdown document, one table row per property (docs/claims.md)")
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


def summary_line(props: list[dict]) -> str:
    """``N properties: a claim, b differential, …`` (kinds with no property left out)."""
    counts = {k: sum(p["kind"] == k for p in props) for k in KINDS}
    return f"{len(props)} properties: " + ", ".join(f"{n} {k}" for k, n in counts.items() if n)


MARKDOWN_HEADER = """\
# The properties rdverify checks

Generated from the property registry by `rdverify list --markdown` (do not edit by hand:
regenerate with `rdverify list --markdown > docs/claims.md`; `tests/test_docs.py` fails when
this file and the registry differ). Every property names the paper's claim it is about and
that claim's LaTeX label; the paper's claims themselves are listed in
[paper-claims.md](paper-claims.md).

Kinds:

- **claim**: a statement the paper proves; it must hold on every generated example, on every
  checked pipeline. A violation fails `pytest` and `rdverify verify`.
- **differential**: two independent solver pipelines must agree (same attack R̂, same optimal
  value of the defense LP); a disagreement fails like a claim.
- **canary**: a statement known to be false (a weakened or over-general version of a claim);
  the search must refute it, which shows that the generators and checks can find a
  counterexample. A canary that is *not* refuted fails the run.
- **conjecture**: a statement whose truth is not known; hunted for counterexamples (`rdverify
  hunt`), reported, never a failure.

*Conditional* properties have a precondition (e.g. Theorem 2's Γ(πD) ≥ Γ(π†) on Θ^{ε†}); the
runner's vacuity guard requires enough generated examples to meet it.
"""

MARKDOWN_COLUMNS = ["id", "kind", "claim", "label", "conditional", "statement", "module"]


def _cell(value: object) -> str:
    if isinstance(value, bool):
        return "yes" if value else "no"
    text = " ".join(str(value).split()).replace("|", "\\|")
    return text


def markdown(props: list[dict]) -> str:
    """The Markdown document of ``docs/claims.md``: the header, one table row per property."""
    lines = [MARKDOWN_HEADER.rstrip("\n"), ""]
    lines.append("| " + " | ".join(MARKDOWN_COLUMNS) + " |")
    lines.append("|" + "---|" * len(MARKDOWN_COLUMNS))
    for p in props:
        cells = [_cell(p[c]) for c in MARKDOWN_COLUMNS]
        for i in (0, 3, 6):  # id, label, module as code
            cells[i] = f"`{cells[i]}`"
        lines.append("| " + " | ".join(cells) + " |")
    lines += ["", summary_line(props) + ".", ""]
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    from rdverify.cli.output import print_json

    props = rows(args.kinds)
    if args.json:
        print_json(props)
        return 0
    if args.markdown:
        print(markdown(props), end="")
        return 0
    print(table(props))
    print(summary_line(props))
    return 0
