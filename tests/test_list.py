"""``rdverify list [--json]``: every registered property, with its metadata (issue 3)."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from rdverify.cli import main
from rdverify.suite.property import KINDS, all_properties

FIELDS = {"id", "claim", "label", "kind", "statement", "module"}
PAPER_CLAIMS = Path(__file__).resolve().parents[1] / "docs" / "paper-claims.md"
"""The paper's claims (transcribed from its LaTeX source), committed with the repository."""


def listed(capsys, *args: str) -> list[dict]:
    assert main(["list", "--json", *args]) == 0
    return json.loads(capsys.readouterr().out)


def test_json_lists_every_property_with_its_metadata(capsys):
    props = listed(capsys)
    registry = all_properties()
    assert [p["id"] for p in props] == sorted(registry)
    for p in props:
        assert FIELDS <= set(p), p
        reg = registry[p["id"]]
        assert (p["claim"], p["label"], p["kind"], p["statement"], p["module"]) == (
            reg.claim, reg.label, reg.kind, reg.statement, reg.module)
        assert p["kind"] in KINDS
        assert p["module"].startswith("rdverify.properties.prop_")
        assert p["statement"] and p["claim"] and p["label"]


def test_json_knows_the_lemma_properties(capsys):
    by_id = {p["id"]: p for p in listed(capsys)}
    assert by_id["lemma7-kkt"]["label"] == "lm.kkt_conditions"
    assert by_id["lemma1-cone-sufficient"]["kind"] == "claim"
    assert by_id["diff-attack-unique"]["kind"] == "differential"
    assert by_id["lemma10-zeta-nonneg"]["conditional"] is True


def test_kind_filter(capsys):
    props = listed(capsys, "--kind", "differential", "--kind", "canary")
    assert props and {p["kind"] for p in props} <= {"differential", "canary"}
    assert len(props) == sum(p.kind in ("differential", "canary") for p in all_properties().values())


def test_table_has_one_row_per_property(capsys):
    assert main(["list"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0].split()[:4] == ["id", "kind", "claim", "label"]
    ids = [line.split()[0] for line in out[2:] if line and not line[0].isdigit()]
    assert ids == sorted(all_properties())
    assert re.match(r"\d+ properties: ", out[-1])


def test_bad_kind_is_a_usage_error(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["list", "--kind", "theorem"])
    assert exc.value.code == 2
    assert capsys.readouterr().err.startswith("rdverify: error:")


def paper_claims() -> list[tuple[str, str]]:
    """(claim, label) of every row of docs/paper-claims.md's claims table (before "Reproduction claims")."""
    text = PAPER_CLAIMS.read_text(encoding="utf-8").split("Reproduction claims")[0]
    return [(m.group(1), m.group(2)) for m in re.finditer(
        r"^\| ((?:Lemma|Theorem|Proposition|Corollary) \d+) \| ([^ |]+)", text, re.M)]


def test_claim_labels_of_my_lemmas_are_covered(capsys):
    """Every lemma/corollary label of docs/paper-claims.md's first table has a `claim` property."""
    labels = {label for claim, label in paper_claims() if claim.startswith(("Lemma", "Corollary"))}
    assert len(labels) == 13
    claimed = {p["label"] for p in listed(capsys) if p["kind"] == "claim"}
    assert labels <= claimed, labels - claimed


def test_every_paper_claim_has_a_claim_property_with_its_number(capsys):
    """Each claim of the paper (number and label) is checked by a `claim` property naming both."""
    rows = paper_claims()
    assert len(rows) == 23 and len({label for _, label in rows}) == 23
    props = [p for p in listed(capsys) if p["kind"] == "claim"]
    for claim, label in rows:
        named = [p["id"] for p in props if p["label"] == label and re.match(rf"{claim}\b", p["claim"])]
        assert named, f"{claim} ({label}): no claim property"


def test_every_property_label_occurs_in_the_paper_claims(capsys):
    """No property cites a label that docs/paper-claims.md does not know."""
    text = PAPER_CLAIMS.read_text(encoding="utf-8")
    unknown = {label for label in {p["label"] for p in listed(capsys)}
               if not re.search(rf"(?<![\w.]){re.escape(label)}(?!\w)", text)}
    assert not unknown, unknown
