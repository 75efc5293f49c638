"""``rdverify list [--json]``: every registered property, with its metadata (issue 3)."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from rdverify.cli import main
from rdverify.suite.property import KINDS, all_properties

FIELDS = {"id", "claim", "label", "kind", "statement", "module"}
CLAIMS = Path(__file__).resolve().parents[1].parent / "shared" / "CLAIMS.md"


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


@pytest.mark.skipif(not CLAIMS.exists(), reason="CLAIMS.md not available")
def test_claim_labels_of_my_lemmas_are_covered(capsys):
    """Every lemma/corollary label of CLAIMS.md's first table has a `claim` property."""
    text = CLAIMS.read_text().split("Reproduction claims")[0]
    labels = {m.group(2) for m in re.finditer(r"^\| (Lemma \d+|Corollary 1) \| ([^ |]+)", text, re.M)}
    assert len(labels) == 13
    claimed = {p["label"] for p in listed(capsys) if p["kind"] == "claim"}
    assert labels <= claimed, labels - claimed
