"""The documentation stands alone: docs/claims.md is up to date, the JSON Schemas of docs/schemas
validate real files (and reject broken ones), README.md is short, every relative link resolves,
and no file refers to a folder outside the repository."""

from __future__ import annotations

import copy
import json
import math
import re
import subprocess
from pathlib import Path
from typing import Any

import pytest
from jsonschema import Draft202012Validator
from referencing import Registry, Resource

from rdverify.cli import main
from rdverify.core.io import jsonable
from rdverify.core.mdpfile import mdp_to_dict
from rdverify.envs.paper import ENVIRONMENTS, chain
from rdverify.suite.case import CASE_FORMAT, Case

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
SCHEMAS = DOCS / "schemas"
README_MAX_LINES = 200
FORMATS = ("mdp", "case", "report", "summary", "regression", "certificate")
PROTOCOL = ("impl-request", "impl-answer")
"""The JSON-lines protocol of external implementations (docs/implementations.md)."""


# ---------------------------------------------------------------- docs/claims.md


def test_claims_md_is_the_output_of_rdverify_list_markdown(capsys):
    """docs/claims.md is generated: regenerate with `rdverify list --markdown > docs/claims.md`."""
    assert main(["list", "--markdown"]) == 0
    out = capsys.readouterr().out
    assert out == (DOCS / "claims.md").read_text(encoding="utf-8"), (
        "docs/claims.md is out of date: run `rdverify list --markdown > docs/claims.md`")


def test_list_markdown_has_one_row_per_property(capsys):
    from rdverify.suite.property import all_properties

    assert main(["list", "--markdown"]) == 0
    rows = [line for line in capsys.readouterr().out.splitlines() if line.startswith("| `")]
    assert [r.split("`")[1] for r in rows] == sorted(all_properties())
    assert all(r.count(" | ") == 6 for r in rows), "a statement's '|' must be escaped"


# ---------------------------------------------------------------- JSON Schemas


def _schemas() -> dict[str, dict[str, Any]]:
    return {p.name: json.loads(p.read_text(encoding="utf-8")) for p in sorted(SCHEMAS.glob("*.schema.json"))}


def validator(name: str) -> Draft202012Validator:
    """A draft 2020-12 validator for docs/schemas/<name>.schema.json, resolving its sibling $refs."""
    schemas = _schemas()
    registry = Registry().with_resources(
        (file, Resource.from_contents(schema)) for file, schema in schemas.items())
    return Draft202012Validator(schemas[f"{name}.schema.json"], registry=registry)


def assert_valid(name: str, instance: object) -> None:
    errors = sorted(validator(name).iter_errors(instance), key=lambda e: list(e.absolute_path))
    assert not errors, "\n".join(f"{list(e.absolute_path)}: {e.message[:300]}" for e in errors[:5])


def assert_invalid(name: str, instance: object) -> None:
    assert not validator(name).is_valid(instance), f"{name} schema accepted a broken instance"


def test_every_schema_is_a_valid_draft_2020_12_schema():
    schemas = _schemas()
    assert sorted(schemas) == sorted(f"{n}.schema.json" for n in FORMATS + PROTOCOL)
    for schema in schemas.values():
        assert schema["$schema"] == "https://json-schema.org/draft/2020-12/schema"
        Draft202012Validator.check_schema(schema)


def test_mdp_schema_validates_a_written_mdp_file(tmp_path, capsys):
    out = tmp_path / "f.json"
    assert main(["attack", "--env", "chain", "--epsilon", "0.1", "--out", str(out)]) == 0
    capsys.readouterr()
    data = json.loads(out.read_text(encoding="utf-8"))
    assert data["format"] == "rdverify.mdp/1"
    assert_valid("mdp", data)
    for name in ("navigation", "gridworld", "bandit"):
        assert_valid("mdp", json.loads(json.dumps(mdp_to_dict(ENVIRONMENTS[name]()))))

    for broken in (
        {k: v for k, v in data.items() if k != "rewards"},  # a required key missing
        {**data, "format": "rdverify.mdp/2"},
        {**data, "gamma": 1.0},  # γ ∈ [0, 1)
        {**data, "target": [0.5] * len(data["rewards"])},  # actions are integers
        {**data, "rewards": [[0.0]] * len(data["rewards"])},  # an MDP has at least 2 actions
        {**data, "unknown": 1},
    ):
        assert_invalid("mdp", broken)


def _case_dict(case: Case) -> dict[str, Any]:
    return json.loads(json.dumps(jsonable(case.to_dict())))


def test_case_schema_validates_case_dicts():
    case = Case(mdp=chain(5), epsilon=0.1, epsilon_defense=math.inf, extra={"alpha": [0.5, 1.0]},
                family="chain")
    data = _case_dict(case)
    assert data["format"] == CASE_FORMAT and data["epsilon_defense"] == "inf"
    assert_valid("case", data)
    assert_valid("case", _case_dict(Case(mdp=chain(4), epsilon=0.2, epsilon_defense=0.3)))

    no_target = copy.deepcopy(data)
    del no_target["mdp"]["target"]
    for broken in (
        no_target,  # a case's MDP needs its target π†
        {k: v for k, v in data.items() if k != "epsilon"},
        {**data, "epsilon_defense": "infinity"},
        {**data, "extra": []},
    ):
        assert_invalid("case", broken)


@pytest.fixture(scope="module")
def verify_run(tmp_path_factory) -> Path:
    """A short real `rdverify verify` run (a canary, refuted within seconds): its reports dir."""
    reports = tmp_path_factory.mktemp("verify-reports")
    code = main(["verify", "--property", "canary-target-certifies", "--time", "30",
                 "--workers", "1", "--reports-dir", str(reports)])
    assert code == 0
    return reports


def test_report_schema_validates_a_real_report(verify_run, capsys):
    capsys.readouterr()
    paths = sorted((verify_run / "failures").glob("*.json"))
    assert paths, "the canary wrote no report"
    data = json.loads(paths[0].read_text(encoding="utf-8"))
    assert_valid("report", data)

    no_instance = {k: v for k, v in data.items() if k != "instance"}
    bad_verdict = copy.deepcopy(data)
    bad_verdict["outcomes"][0]["verdict"] = "fine"
    bad_case = copy.deepcopy(data)
    bad_case["instance"]["mdp"]["gamma"] = 2
    for broken in (no_instance, bad_verdict, bad_case, {**data, "hash": "xyz"},
                   {**data, "format": "rdverify.summary/1"}):
        assert_invalid("report", broken)


def test_summary_schema_validates_a_real_summary(verify_run, capsys):
    capsys.readouterr()
    data = json.loads((verify_run / "summary.json").read_text(encoding="utf-8"))
    assert data["format"] == "rdverify.summary/1"
    assert_valid("summary", data)
    assert_valid("summary", {**data, "mode": "hunt", "database": str(verify_run / "hunt-db")})

    bad_row = copy.deepcopy(data)
    bad_row["properties"][0]["examples"] = -1
    for broken in (bad_row, {**data, "mode": "fuzz"}, {k: v for k, v in data.items() if k != "ok"}):
        assert_invalid("summary", broken)


def test_regression_schema_validates_the_committed_corpus():
    paths = sorted((ROOT / "reports" / "regressions").glob("*.json"))
    assert paths
    for path in paths:
        data = json.loads(path.read_text(encoding="utf-8"))
        assert_valid("regression", data)
    assert_invalid("regression", {**data, "expect": "maybe"})
    assert_invalid("regression", {k: v for k, v in data.items() if k != "instance"})


# ---------------------------------------------------------------- README and links


def test_readme_is_short():
    lines = (ROOT / "README.md").read_text(encoding="utf-8").splitlines()
    assert len(lines) <= README_MAX_LINES, f"README.md has {len(lines)} lines (at most {README_MAX_LINES})"


def test_readme_keeps_the_two_setup_commands():
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    assert "pip install -e . && rdverify verify" in text
    assert ('pip install -e ".[test]" && ruff check . && lint-imports && mypy rdverify'
            ' && coverage run -m pytest && coverage report') in text


_FENCE = re.compile(r"^\s*(`{3,}|~{3,})")
_LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)")


def _prose(text: str, keep_code: bool = False) -> list[str]:
    """The lines of a Markdown text outside fenced code blocks, with inline code removed (or kept)."""
    out, fence = [], ""
    for line in text.splitlines():
        m = _FENCE.match(line)
        if fence:
            closing = m is not None and m.group(1)[0] == fence[0] and len(m.group(1)) >= len(fence)
            if closing and line.strip() == m.group(1):
                fence = ""
            continue
        if m:
            fence = m.group(1)
            continue
        out.append(line if keep_code else re.sub(r"`[^`]*`", "", line))
    return out


def _anchors(path: Path) -> set[str]:
    """GitHub's heading anchors of a Markdown file."""
    anchors = set()
    for line in _prose(path.read_text(encoding="utf-8"), keep_code=True):
        m = re.match(r"#{1,6}\s+(.*)", line)
        if m:
            slug = re.sub(r"[^\w\- ]", "", m.group(1).strip().lower()).replace(" ", "-")
            anchors.add(slug)
    return anchors


def _markdown_files() -> list[Path]:
    return [ROOT / "README.md", *sorted(DOCS.glob("*.md"))]


def test_every_relative_link_points_at_an_existing_file():
    problems = []
    for md in _markdown_files():
        for line in _prose(md.read_text(encoding="utf-8")):
            for target in _LINK.findall(line):
                if re.match(r"[a-z][a-z0-9+.-]*:", target):  # http:, https:, mailto: …
                    continue
                file, _, anchor = target.partition("#")
                dest = (md.parent / file).resolve() if file else md
                where = f"{md.relative_to(ROOT)}: {target}"
                if ROOT != dest and ROOT not in dest.parents:
                    problems.append(f"{where} (outside the repository)")
                elif not dest.exists():
                    problems.append(f"{where} (no such file)")
                elif anchor and dest.suffix == ".md" and anchor not in _anchors(dest):
                    problems.append(f"{where} (no such heading)")
    assert not problems, "\n".join(problems)


def test_every_source_path_the_docs_name_exists():
    """`rdverify/…`, `tests/…`, `strategies/…`, `properties/…` paths in the docs are real (outputs
    under reports/ and patterns with placeholders are not checked)."""
    pattern = re.compile(r"`((?:rdverify|tests|strategies|properties)/[^`\s]*)`")
    missing = []
    for md in _markdown_files():
        for path in pattern.findall(md.read_text(encoding="utf-8")):
            if not re.search(r"[<*…]", path) and not (ROOT / path).exists():
                missing.append(f"{md.relative_to(ROOT)}: {path}")
    assert not missing, "\n".join(missing)


def test_docs_mention_every_file_format():
    text = (DOCS / "formats.md").read_text(encoding="utf-8")
    for name in FORMATS:
        assert f"rdverify.{name}/1" in text and f"schemas/{name}.schema.json" in text


# ---------------------------------------------------------------- nothing outside the repository


def _tracked_files() -> list[Path]:
    try:
        out = subprocess.run(["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, check=True,
                             timeout=30).stdout
    except (OSError, subprocess.SubprocessError):
        pytest.skip("not a git checkout")
    return [ROOT / name for name in out.decode().split("\0") if name]


def test_no_tracked_file_refers_to_the_folder_beside_the_repository():
    """No file refers to the folder next to the checkout that the paper's claims and environments
    were copied from (docs/paper-claims.md, docs/environments.md): the repository stands alone."""
    needle = "".join(["..", "/", "sha", "red"]).encode()  # spelled in pieces: this file must not match itself
    hits = [str(path.relative_to(ROOT)) for path in _tracked_files()
            if path.is_file() and needle in path.read_bytes()]
    assert not hits, hits


def test_ci_runs_exactly_the_readme_test_command():
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    ci = (ROOT / ".ci" / "run").read_text(encoding="utf-8")
    command = ('pip install -e ".[test]" && ruff check . && lint-imports && mypy rdverify'
               ' && coverage run -m pytest && coverage report')
    assert command in readme and command in ci.splitlines()
