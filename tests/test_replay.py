"""Replay verdicts (reproduces / backend-specific / numerical / does-not-reproduce) and the corpus."""

from __future__ import annotations

import json

import numpy as np
import pytest

from rdverify.campaign.regressions import check_regression, judge_regression, load_regression, promote
from rdverify.campaign.replay import ReplayVerdict, replay, triage
from rdverify.campaign.reports import read_report, write_report
from rdverify.cli import main
from rdverify.core.errors import InvalidInput
from rdverify.core.tolerances import DEFAULT, TIGHT, Accuracy
from rdverify.envs.paper import environment
from rdverify.suite.case import Case
from rdverify.suite.property import Kind, Outcome, Verdict, get_property, holds
from rdverify.suite.runner import Failure, evaluate
from tests.test_reports import CHAIN, canary_failure, make_prop

LOOSE = Accuracy(1e-3)


def raw_iterate_on_the_boundary(case, ctx):
    """At the attack's optimum some constraint (Φ R̂)_k ≤ −ε is active; the *raw* piqp iterate
    (unpolished, solved at the context's accuracy) must lie on it to a fixed 1e-8.

    Interior-point iterates stop strictly inside the feasible set, about the solver accuracy
    away from the boundary, so this fails at loose accuracy (1e-3) on every pipeline and
    holds at tight accuracy (1e-11): a failure that is numerical by construction.
    """
    from rdverify.pipelines.attack import attack_problem
    from rdverify.solvers.piqp_ import solve_qp_piqp

    problem = attack_problem(case.mdp, ctx.attack().nb, case.epsilon)
    x = solve_qp_piqp(problem, ctx.accuracy).x
    gap = float(np.min(np.abs(problem.G @ x - problem.h)))
    return holds(1e-8 - gap, 0.0, {"min_constraint_gap": gap})


NUMERIC = make_prop("test-raw-iterate", Kind.CLAIM, raw_iterate_on_the_boundary)


def report_of(prop, case, accuracy, tmp_path, outcomes=None):
    outs = outcomes if outcomes is not None else evaluate(prop, case, accuracy, ["piqp+scipy", "cvxpy+cvxpy"])
    return read_report(write_report(Failure(prop, case, outs, accuracy=accuracy), tmp_path))


def test_reproduces_and_exits_1(tmp_path, capsys) -> None:
    path = write_report(canary_failure(), tmp_path)
    result = replay(read_report(path))
    assert result.verdict == ReplayVerdict.REPRODUCES and result.exit_status == 1
    assert set(result.violating) == {o.pipeline for o in result.tight} and len(result.violating) >= 2
    assert main(["replay", str(path)]) == 1
    assert "verdict: reproduces" in capsys.readouterr().out
    assert main(["replay", str(path), "--json"]) == 1
    data = json.loads(capsys.readouterr().out)
    assert data["verdict"] == "reproduces" and data["tight_accuracy"] == TIGHT.eps


def test_numerical_violation_vanishes_at_tight_accuracy(tmp_path) -> None:
    loose = evaluate(NUMERIC, CHAIN, LOOSE, ["piqp+scipy", "cvxpy+cvxpy"])
    assert all(o.verdict == Verdict.VIOLATION for o in loose)  # the instance really fails at loose accuracy
    tight = evaluate(NUMERIC, CHAIN, TIGHT, ["piqp+scipy", "cvxpy+cvxpy"])
    assert all(o.verdict == Verdict.PASS for o in tight)
    result = replay(report_of(NUMERIC, CHAIN, LOOSE, tmp_path), prop=NUMERIC)
    assert result.verdict == ReplayVerdict.NUMERICAL and result.exit_status == 0 and result.violating == ()
    assert "gone at tight accuracy" in result.message
    # the same instance found at the default accuracy does not fail at all
    at_default = replay(report_of(NUMERIC, CHAIN, DEFAULT, tmp_path), prop=NUMERIC)
    assert at_default.verdict == ReplayVerdict.NOT_REPRODUCED


def test_backend_specific_names_the_backend(tmp_path) -> None:
    prop = make_prop("test-cvxpy-only", Kind.CLAIM,
                     lambda case, ctx: holds(-1.0 if ctx.pipeline == "cvxpy+cvxpy" else 1.0, 0.0))
    result = replay(report_of(prop, CHAIN, DEFAULT, tmp_path), prop=prop)
    assert result.verdict == ReplayVerdict.BACKEND_SPECIFIC and result.violating == ("cvxpy+cvxpy",)
    assert result.exit_status == 0 and "cvxpy+cvxpy only" in result.message


def test_fixed_claim_does_not_reproduce_and_exits_0(tmp_path, capsys) -> None:
    prop = get_property("lemma7-kkt")  # holds on the chain: this "violation" was fabricated
    fake = [Outcome(Verdict.VIOLATION, -1.0, pipeline="piqp+scipy")]
    path = write_report(Failure(prop, CHAIN, fake), tmp_path)
    assert main(["replay", str(path)]) == 0
    assert "verdict: does-not-reproduce" in capsys.readouterr().out


def test_triage_keeps_the_loose_verdict_when_a_tight_solve_is_impossible() -> None:
    v, p, i = (Outcome(Verdict.VIOLATION, -1.0, pipeline="a"), Outcome(Verdict.PASS, 1.0, pipeline="a"),
               Outcome(Verdict.INCONCLUSIVE, pipeline="a"))
    b = Outcome(Verdict.VIOLATION, -1.0, pipeline="b")
    assert triage([v, b], [i, b])[0] == ReplayVerdict.REPRODUCES  # not dismissed as numerical
    assert triage([v, b], [p, b])[:2] == (ReplayVerdict.BACKEND_SPECIFIC, ("b",))
    assert triage([v], [p])[0] == ReplayVerdict.NUMERICAL
    assert triage([i], [i])[0] == ReplayVerdict.INCONCLUSIVE


def test_unknown_property_in_report(tmp_path) -> None:
    path = write_report(canary_failure(), tmp_path)
    data = json.loads(path.read_text())
    data["property"]["id"] = "no-such-property"
    path.write_text(json.dumps(data))
    with pytest.raises(InvalidInput, match="unknown property"):
        replay(read_report(path))


# ---------------------------------------------------------------- the regression corpus


def test_promote_canary_regression_still_refutes(tmp_path, capsys) -> None:
    report = write_report(canary_failure(), tmp_path / "reports")
    corpus = tmp_path / "regressions"
    assert main(["promote", str(report), "--regressions-dir", str(corpus)]) == 0
    assert "must still be refuted" in capsys.readouterr().out
    files = sorted(corpus.glob("*.json"))
    assert [f.stem for f in files] == [report.stem]
    assert promote(report, corpus) == files[0]  # promoting again: the same file
    reg = load_regression(files[0])
    assert reg.data["expect"] == "refuted" and reg.case.digest() == CHAIN.digest()
    ok, message = check_regression(reg)
    assert ok and message.startswith(f"{files[0].name}: still refuted on ")


def test_claim_regression_must_hold(tmp_path) -> None:
    prop = get_property("lemma7-kkt")
    fake = [Outcome(Verdict.VIOLATION, -1.0, pipeline="piqp+scipy")]
    report = write_report(Failure(prop, CHAIN, fake), tmp_path)
    reg = load_regression(promote(report, tmp_path / "corpus"))
    assert reg.data["expect"] == "holds"
    assert check_regression(reg)[0]  # lemma 7 holds on this instance: the "bug" is fixed
    still_broken = make_prop("lemma7-kkt", Kind.CLAIM, lambda case, ctx: holds(-1.0, 0.0))
    ok, message = check_regression(reg, prop=still_broken)
    assert not ok and "still violated" in message


def test_canary_regression_that_no_longer_refutes_fails(tmp_path) -> None:
    reg = load_regression(promote(write_report(canary_failure(), tmp_path), tmp_path / "corpus"))
    silent = make_prop("canary-target-certifies", Kind.CANARY, lambda case, ctx: holds(1.0, 0.0))
    ok, message = check_regression(reg, prop=silent)
    assert not ok and "no longer refuted" in message


def test_inconclusive_claim_regression_fails() -> None:
    prop = make_prop("c", Kind.CLAIM, None)
    outs = [Outcome(Verdict.PASS, 1.0, pipeline="a"), Outcome(Verdict.INCONCLUSIVE, pipeline="b")]
    ok, message = judge_regression(prop, outs)
    assert not ok and "inconclusive" in message


def test_bad_regression_and_promote_inputs(tmp_path, capsys) -> None:
    bad = tmp_path / "x.json"
    bad.write_text('{"format": "rdverify.regression/1", "property": {"id": "lemma7-kkt"}, "instance": 3}')
    with pytest.raises(InvalidInput, match="instance"):
        load_regression(bad)
    bad.write_text('{"format": "rdverify.report/1"')
    with pytest.raises(SystemExit) as exc:
        main(["promote", str(bad), "--regressions-dir", str(tmp_path / "c")])
    assert exc.value.code == 2 and "not valid JSON" in capsys.readouterr().err
    assert not (tmp_path / "c").exists()


def test_case_roundtrip_is_what_replay_uses(tmp_path) -> None:
    rep = read_report(write_report(canary_failure(Case(environment("bandit"), epsilon=0.3)), tmp_path))
    assert rep.case.epsilon == 0.3 and rep.case.mdp.n_actions == 7
