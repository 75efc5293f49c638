"""Failure reports: schema, deduplication, atomic writing, JSON-only validated reading, pytest plugin."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from rdverify.campaign import reports
from rdverify.campaign.reports import REPORT_FORMAT, read_report, write_report
from rdverify.cli import main
from rdverify.core.errors import InvalidInput
from rdverify.core.tolerances import DEFAULT
from rdverify.envs.paper import environment
from rdverify.suite.case import Case, case_from_dict
from rdverify.suite.property import Kind, Outcome, Property, Verdict, get_property, holds
from rdverify.suite.runner import Failure, evaluate

CHAIN = Case(environment("chain"), epsilon=0.1)
"""The paper's chain with its target: the attack changes rewards, so the canary is violated."""


def canary_failure(case: Case = CHAIN, pipelines: list[str] | None = None) -> Failure:
    prop = get_property("canary-target-certifies")
    outs = evaluate(prop, case, DEFAULT, pipelines or ["piqp+scipy", "cvxpy+cvxpy"])
    assert all(o.verdict == Verdict.VIOLATION for o in outs)
    return Failure(prop, case, outs, blob="@reproduce_failure('x', b'AA==')", seed=7)


def make_prop(pid: str, kind: Kind, check, strategy=None) -> Property:
    """A throwaway property (not registered unless a test does so)."""
    from rdverify.strategies import cases

    return Property(id=pid, claim="Test claim", label="test.label", statement=f"{pid} statement",
                    kind=kind, strategy=strategy or (lambda: cases()), check=check, module=__name__)


@pytest.fixture(scope="module")
def written(tmp_path_factory) -> tuple[Path, dict]:
    path = write_report(canary_failure(), tmp_path_factory.mktemp("rep"), mode="test", profile="ci")
    return path, json.loads(path.read_text())


def test_report_schema(written) -> None:
    path, data = written
    assert path.parent.name == "failures" and path.name.startswith("canary-target-certifies-")
    assert data["format"] == REPORT_FORMAT and data["schema_version"] == 1
    assert data["property"]["id"] == "canary-target-certifies"
    for key in ("claim", "label", "statement", "kind"):
        assert data["property"][key]
    # the instance: an MDP file with R̄ and π†, plus ε†, εD and the tolerance — rebuilds the case
    inst = data["instance"]
    assert inst["mdp"]["format"] == "rdverify.mdp/1" and inst["mdp"]["target"] == [1, 1, 1, 1]
    assert case_from_dict(inst).digest() == CHAIN.digest()
    assert data["parameters"]["epsilon"] == 0.1 and data["parameters"]["epsilon_defense"] == "inf"
    assert data["accuracy"]["solver_eps"] == DEFAULT.eps and data["accuracy"]["claim_tolerance"] > 0
    assert data["pipelines"] == data["violating_pipelines"] == ["piqp+scipy", "cvxpy+cvxpy"]
    out = data["outcomes"][0]
    assert out["verdict"] == "violation" and out["margin"] < 0
    assert set(out["values"]) == {"rho_bar_target", "rho_hat_target", "tolerance"}  # both sides, tolerance
    comp = data["computed"]["piqp+scipy"]
    att, dfn = comp["attacks"][0], comp["defenses"][0]
    assert len(att["poisoned_rewards"]) == 4 and att["status"] and att["residuals"]
    for key in ("policy", "epsilon_hat", "tight_set", "psi_max", "status", "residuals"):
        assert key in dfn
    assert set(dfn["scores"]) == {"rho_hat_piD", "rho_bar_piD", "rho_hat_target", "rho_bar_target"}
    assert data["versions"]["numpy"] and data["versions"]["hypothesis"] and data["versions"]["piqp"]
    assert data["found_by"] == {"mode": "test", "profile": "ci", "shrunk": True, "seed": 7,
                                "reproduce_blob": "@reproduce_failure('x', b'AA==')"}
    assert data["replay"].startswith("rdverify replay ") and data["replay"].endswith(path.name)
    md = path.with_suffix(".md").read_text()
    assert "canary-target-certifies" in md and data["replay"] in md and "R̄" in md


def test_report_reads_back(written) -> None:
    path, _ = written
    rep = read_report(path)
    assert rep.property_id == "canary-target-certifies" and rep.accuracy == DEFAULT
    assert rep.case.digest() == CHAIN.digest() and rep.kind == "canary"


def test_same_content_same_file(tmp_path) -> None:
    first = write_report(canary_failure(), tmp_path)
    again = write_report(canary_failure(), tmp_path)
    assert first == again
    names = sorted(p.name for p in (tmp_path / "failures").iterdir())
    assert names == [first.name, first.with_suffix(".md").name]
    other = write_report(canary_failure(Case(environment("chain"), epsilon=0.2)), tmp_path)
    assert other != first and len(list((tmp_path / "failures").glob("*.json"))) == 2


def test_atomic_write_never_leaves_a_torn_report(tmp_path, monkeypatch) -> None:
    path = write_report(canary_failure(), tmp_path)
    before = path.read_bytes()

    def crash(src, dst):
        raise OSError("disk full")

    monkeypatch.setattr(reports.os, "replace", crash)
    failure = canary_failure()
    failure.seed = 99  # different content, same file name
    with pytest.raises(OSError):
        write_report(failure, tmp_path)
    monkeypatch.undo()
    assert path.read_bytes() == before  # the old report is intact
    assert sorted(p.name for p in path.parent.iterdir()) == [path.name, path.with_suffix(".md").name]


def test_atomic_writer_uses_rename(tmp_path, monkeypatch) -> None:
    calls = []
    real = os.replace

    def spy(src, dst):
        assert Path(src).parent == Path(dst).parent and Path(src).name.startswith(".")
        assert Path(src).read_text() == "x"  # fully written before it appears under its name
        assert not Path(dst).exists()
        calls.append(dst)
        real(src, dst)

    monkeypatch.setattr(reports.os, "replace", spy)
    reports.write_text_atomic(tmp_path / "a.json", "x")
    assert calls and (tmp_path / "a.json").read_text() == "x"


@pytest.mark.parametrize("mutate, message", [
    (lambda t: t[: len(t) // 2], "not valid JSON"),
    (lambda t: "", "not valid JSON"),
    (lambda t: "[1, 2, 3]", "expected a JSON object"),
    (lambda t: t.replace(REPORT_FORMAT, "rdverify.report/99"), "format is"),
    (lambda t: json.dumps({**json.loads(t), "instance": {"format": "rdverify.case/1"}}), "missing key"),
    (lambda t: json.dumps(_edit(t, ["instance", "mdp", "transitions"], "nonsense")), "instance"),
    (lambda t: json.dumps(_edit(t, ["instance", "mdp", "transitions"], [[[2.0]]])), "instance"),
    (lambda t: json.dumps(_edit(t, ["accuracy", "solver_eps"], -1)), "solver_eps"),
    (lambda t: json.dumps(_edit(t, ["property"], "canary")), "property"),
    (lambda t: json.dumps(_edit(t, ["outcomes"], 3)), "outcomes"),
    (lambda t: "cos\nsystem\n(S'echo pwned'\ntR.", "not valid JSON"),  # a pickle is never unpickled
])
def test_bad_report_gets_a_clear_error(written, tmp_path, capsys, mutate, message) -> None:
    bad = tmp_path / "bad.json"
    bad.write_text(mutate(written[0].read_text()))
    with pytest.raises(InvalidInput, match=message):
        read_report(bad)
    with pytest.raises(SystemExit) as exc:
        main(["replay", str(bad)])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert err.startswith("rdverify: error: ") and err.count("\n") == 1 and "Traceback" not in err


def _edit(text: str, keys: list[str], value) -> dict:
    data = json.loads(text)
    node = data
    for k in keys[:-1]:
        node = node[k]
    node[keys[-1]] = value
    return data


def test_report_for_an_erroring_check_is_still_written(tmp_path) -> None:
    def check(case, ctx):
        raise RuntimeError("boom")

    prop = make_prop("test-erroring", Kind.CLAIM, check)
    fake = [Outcome(Verdict.VIOLATION, -1.0, pipeline="piqp+scipy")]
    path = write_report(Failure(prop, CHAIN, fake), tmp_path)
    data = json.loads(path.read_text())
    assert "RuntimeError: boom" in data["computed"]["piqp+scipy"]["errors"][0]
    assert data["computed"]["piqp+scipy"]["attacks"]  # the default arrows are still recorded


def test_pytest_plugin_writes_reports(tmp_path) -> None:
    """A plain pytest run with --rdverify-reports DIR writes the report of a failing property."""
    (tmp_path / "test_tmp_prop.py").write_text(textwrap.dedent("""
        from hypothesis import given, strategies as st
        from rdverify.suite.case import Case
        from rdverify.envs.paper import environment
        from rdverify.suite.property import Kind, Property, holds
        from rdverify.suite.runner import check_example, property_test

        CASES = [Case(environment("bandit"), epsilon=e) for e in (0.1, 0.2)]
        PROP = Property(id="tmp-false", claim="c", label="l", statement="false", kind=Kind.CLAIM,
                        strategy=lambda: st.sampled_from(CASES), check=lambda case, ctx: holds(-1.0, 0.0),
                        module=__name__)

        @property_test(PROP)
        @given(PROP.strategy())
        def test_false(case):
            check_example(PROP, case)
    """))
    out = tmp_path / "out"
    res = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "test_tmp_prop.py",
                          "--rdverify-reports", str(out)], cwd=tmp_path, capture_output=True, text=True,
                         timeout=120)
    assert res.returncode == 1, res.stdout + res.stderr  # the claim fails ...
    files = sorted((out / "failures").glob("tmp-false-*.json"))
    assert len(files) == 1, res.stdout  # ... and its shrunk example is reported once
    assert "rdverify failure reports" in res.stdout
    rep = read_report(files[0])
    assert rep.data["found_by"]["mode"] == "pytest" and rep.case.epsilon == 0.1  # shrunk to the first


def test_report_reuses_the_solves_it_was_checked_with(tmp_path) -> None:
    calls = []

    def check(case, ctx):
        calls.append(ctx.pipeline)
        att = ctx.attack()
        return holds(-att.distance, 0.0, {"distance": att.distance})

    prop = make_prop("test-counting", Kind.CANARY, check)
    contexts: list = []
    outs = evaluate(prop, CHAIN, DEFAULT, ["piqp+scipy", "cvxpy+cvxpy"], contexts)
    data = json.loads(write_report(Failure(prop, CHAIN, outs, contexts=contexts), tmp_path).read_text())
    assert calls == ["piqp+scipy", "cvxpy+cvxpy"]  # not re-run for the report
    for pipe in ("piqp+scipy", "cvxpy+cvxpy"):
        att = data["computed"][pipe]["attacks"][0]
        assert att["distance"] == pytest.approx(data["outcomes"][0]["values"]["distance"], rel=1e-6)
        assert data["computed"][pipe]["defenses"]  # the default arrow completed
