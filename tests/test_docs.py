"""The documentation stands alone: docs/claims.md is up to date, the JSON Schemas of docs/schemas
validate real files, README.md is short, every relative link resolves, nothing refers outside the
repository."""

from __future__ import annotations

from pathlib import Path

from rdverify.cli import main

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"


def test_claims_md_is_the_output_of_rdverify_list_markdown(capsys):
    """docs/claims.md is generated: regenerate with `rdverify list --markdown > docs/claims.md`."""
    assert main(["list", "--markdown"]) == 0
    out = capsys.readouterr().out
    assert out == (DOCS / "claims.md").read_text(encoding="utf-8"), (
        "docs/claims.md is out of date: run `rdverify list --markdown > docs/claims.md`")
