"""Exact certificates (issue 11): canary refutations proved, float-only failures dismissed,
tampered certificates rejected, degenerate instances never given a wrong verdict."""

from __future__ import annotations

import copy
import json

import pytest

from rdverify.campaign.reports import write_report
from rdverify.core.io import read_json
from rdverify.core.tolerances import DEFAULT
from rdverify.exact.certificate import certify
from rdverify.exact.check import (
    CERTIFIED,
    NOT_CERTIFIED,
    NOT_COUNTEREXAMPLE,
    Rejected,
    check_certificate,
    verdict_of,
)
from rdverify.exact.rational import decimal, exact, parse, text
from rdverify.suite.case import case_from_dict
from rdverify.suite.property import Outcome, Verdict, get_property
from rdverify.suite.runner import Failure, evaluate

# The shrunk instances `rdverify verify --property ID --time 40 --workers 1` (canaries) and
# `rdverify hunt --property conj-hat-influence-general --time 2m --workers 1` found on 2026-12-16
# (the report's "instance" object, verbatim).
FOUND: dict[str, dict] = {
    "canary-defense-never-worse": {
        "epsilon": 0.05,
        "epsilon_defense": "inf",
        "extra": {"alpha": [0.0, 0.0], "alpha_scale": 1.0},
        "family": "hub",
        "format": "rdverify.case/1",
        "mdp": {
            "format": "rdverify.mdp/1",
            "gamma": 0.9,
            "initial": [1.0, 0.0],
            "name": "hub",
            "rewards": [[0.0, 0.0], [0.0, 0.0]],
            "target": [1, 0],
            "transitions": [[[0.975, 0.025], [0.975, 0.025]], [[0.975, 0.025], [0.975, 0.025]]],
        },
        "tolerance": 0.0001,
    },
    "canary-half-factor-general": {
        "epsilon": 0.05,
        "epsilon_defense": "inf",
        "extra": {"alpha": [0.25, 0.0], "alpha_scale": 10.0},
        "family": "sparse",
        "format": "rdverify.case/1",
        "mdp": {
            "format": "rdverify.mdp/1",
            "gamma": 0.9,
            "initial": [1.0, 0.0],
            "name": "sparse",
            "rewards": [[0.0, 0.0], [0.0, 0.0]],
            "target": [1, 0],
            "transitions": [
                [[0.9500000000000001, 0.05], [0.9500000000000001, 0.05]],
                [[0.05, 0.9500000000000001], [0.9500000000000001, 0.05]],
            ],
        },
        "tolerance": 0.0001,
    },
    "canary-target-certifies": {
        "epsilon": 0.05,
        "epsilon_defense": "inf",
        "extra": {},
        "family": "bandit",
        "format": "rdverify.case/1",
        "mdp": {
            "format": "rdverify.mdp/1",
            "gamma": 0.9,
            "initial": [1.0],
            "name": "bandit",
            "rewards": [[0.0, 0.0]],
            "target": [1],
            "transitions": [[[1.0], [1.0]]],
        },
        "tolerance": 0.0001,
    },
    "canary-thm2-without-condition": {
        "epsilon": 0.35,
        "epsilon_defense": "inf",
        "extra": {"alpha": [0.0, 0.0], "alpha_scale": 1.0},
        "family": "hub",
        "format": "rdverify.case/1",
        "mdp": {
            "format": "rdverify.mdp/1",
            "gamma": 0.9,
            "initial": [1.0, 0.0],
            "name": "hub",
            "rewards": [[1.0, 2.0], [0.0, 0.5]],
            "target": [1, 1],
            "transitions": [[[0.975, 0.025], [0.975, 0.025]], [[0.975, 0.025], [0.025, 0.975]]],
        },
        "tolerance": 0.0001,
    },
    "canary-underestimate-moves": {
        "epsilon": 0.05,
        "epsilon_defense": 0.025,
        "extra": {},
        "family": "special",
        "format": "rdverify.case/1",
        "mdp": {
            "format": "rdverify.mdp/1",
            "gamma": 0.5,
            "initial": [0.25, 0.75],
            "name": "special",
            "rewards": [[0.0, 1.0, 1.0], [0.0, 0.0, 0.0]],
            "target": [0, 2],
            "transitions": [
                [
                    [0.41000000000000003, 0.5900000000000001],
                    [0.41000000000000003, 0.5900000000000001],
                    [0.41000000000000003, 0.5900000000000001],
                ],
                [[0.05, 0.9500000000000001], [0.05, 0.9500000000000001], [0.05, 0.9500000000000001]],
            ],
        },
        "tolerance": 0.0001,
    },
    "conj-hat-influence-general#a1c5a09eb83c": {
        "epsilon": 0.05,
        "epsilon_defense": "inf",
        "extra": {},
        "family": "sparse",
        "format": "rdverify.case/1",
        "mdp": {
            "format": "rdverify.mdp/1",
            "gamma": 0.9,
            "initial": [0.5, 0.5],
            "name": "sparse",
            "rewards": [[0.0, 0.0], [0.0, 0.0]],
            "target": [1, 0],
            "transitions": [
                [[0.05, 0.9500000000000001], [0.9500000000000001, 0.05]],
                [[0.9500000000000001, 0.05], [0.9500000000000001, 0.05]],
            ],
        },
        "tolerance": 0.0001,
    },
    "conj-hat-influence-general#19735567dc08": {
        "epsilon": 0.05,
        "epsilon_defense": "inf",
        "extra": {},
        "family": "chain-4/generated",
        "format": "rdverify.case/1",
        "mdp": {
            "format": "rdverify.mdp/1",
            "gamma": 0.99,
            "initial": [1.0, 0.0, 0.0, 0.0],
            "name": "chain-4/generated",
            "rewards": [[0.0, 0.0], [0.0, 0.0], [0.0, 0.0], [0.0, 0.0]],
            "target": [0, 1, 0, 0],
            "transitions": [
                [
                    [0.9, 0.033333333333333326, 0.033333333333333326, 0.033333333333333326],
                    [0.033333333333333326, 0.9, 0.033333333333333326, 0.033333333333333326],
                ],
                [
                    [0.9, 0.033333333333333326, 0.033333333333333326, 0.033333333333333326],
                    [0.033333333333333326, 0.033333333333333326, 0.9, 0.033333333333333326],
                ],
                [
                    [0.033333333333333326, 0.9, 0.033333333333333326, 0.033333333333333326],
                    [0.033333333333333326, 0.033333333333333326, 0.033333333333333326, 0.9],
                ],
                [
                    [0.033333333333333326, 0.033333333333333326, 0.9, 0.033333333333333326],
                    [0.033333333333333326, 0.033333333333333326, 0.033333333333333326, 0.9],
                ],
            ],
        },
        "tolerance": 0.0001,
    },
}

PIPELINES = ["piqp+scipy"]


def report_for(key: str, tmp_path, outcomes: list[Outcome] | None = None) -> dict:
    """A real failure report: the property evaluated on the stored instance, written by write_report."""
    case = case_from_dict(FOUND[key])
    prop = get_property(key.split("#")[0])
    outs = outcomes if outcomes is not None else evaluate(prop, case, DEFAULT, PIPELINES)
    assert any(o.verdict == Verdict.VIOLATION for o in outs)
    return read_json(write_report(Failure(prop, case, outs), tmp_path))


CANARIES = sorted(k for k in FOUND if k.startswith("canary-"))


@pytest.mark.parametrize("canary", CANARIES)
def test_canary_refutation_is_certified_and_the_checker_agrees(canary, tmp_path) -> None:
    cert = certify(report_for(canary, tmp_path))
    assert cert["verdict"] == CERTIFIED, cert.get("reason")
    margin = parse(cert["margin"]["fraction"])
    if canary == "canary-underestimate-moves":  # strict statement πD ≠ π†: refuted by ψ^{πD} = ψ^{π†}
        assert margin == 0
    else:
        assert margin < 0
    again = check_certificate(json.loads(json.dumps(cert)))
    assert again["verdict"] == CERTIFIED and again["margin"] == margin


def test_float_only_failure_is_not_a_counterexample(tmp_path) -> None:
    """A report whose float outcome is a violation on an instance where the claim holds exactly:
    Theorem 6's πD = π† (εD < ε†) on the canary's instance, its float margin pushed below the claim
    tolerance as a loose solve would (the float run itself passes)."""
    key = "canary-underestimate-moves"
    case = case_from_dict(FOUND[key])
    prop = get_property("thm6-underestimate")
    outs = evaluate(prop, case, DEFAULT, PIPELINES)
    assert all(o.verdict == Verdict.PASS for o in outs)
    rounded = [Outcome(Verdict.VIOLATION, -1e-3, o.values, o.branch, "rounding", o.pipeline) for o in outs]
    report = read_json(write_report(Failure(prop, case, rounded), tmp_path))
    cert = certify(report)
    assert cert["verdict"] == NOT_COUNTEREXAMPLE
    assert parse(cert["margin"]["fraction"]) == 0  # πD = π† exactly: ties, margin exactly 0
    assert check_certificate(cert)["verdict"] == NOT_COUNTEREXAMPLE


@pytest.fixture(scope="module")
def certificate(tmp_path_factory) -> dict:
    return certify(report_for("canary-half-factor-general", tmp_path_factory.mktemp("cert")))


def _bump(q: str) -> str:
    return text(parse(q) + exact(2.0**-60))


@pytest.mark.parametrize(
    "field, reason",
    [
        ("poisoned", "R̂ ≠ R − Φᵀλ"),
        ("duals", "R̂ ≠ R − Φᵀλ"),
        ("transitions", "not a probability distribution"),
        ("verdict", "the verdict is"),
        ("psi", "Bellman flow"),
        ("margin", "margin differs"),
    ],
)
def test_checker_rejects_an_altered_field(certificate, field, reason) -> None:
    assert check_certificate(copy.deepcopy(certificate))["verdict"] == CERTIFIED
    bad = copy.deepcopy(certificate)
    if field == "poisoned":
        bad["attacks"]["R_bar"]["poisoned"][0][0] = _bump(bad["attacks"]["R_bar"]["poisoned"][0][0])
    elif field == "duals":
        bad["attacks"]["R_bar"]["duals"][0] = _bump(bad["attacks"]["R_bar"]["duals"][0])
    elif field == "transitions":
        bad["instance"]["transitions"][0][0][0] = _bump(bad["instance"]["transitions"][0][0][0])
    elif field == "verdict":
        bad["verdict"] = NOT_COUNTEREXAMPLE
    elif field == "psi":
        bad["defenses"]["known"]["psi"][0][0] = _bump(bad["defenses"]["known"]["psi"][0][0])
    else:
        bad["margin"]["fraction"] = "-1/3"
    with pytest.raises(Rejected, match=reason) as err:
        check_certificate(bad)
    assert "\n" not in str(err.value)


def test_ties_in_the_true_rewards(tmp_path) -> None:
    """R̄ = 0 (every action tied): the conjecture's counterexample is certified, with unique λ."""
    key = "conj-hat-influence-general#a1c5a09eb83c"
    assert all(r == 0 for row in FOUND[key]["mdp"]["rewards"] for r in row)
    cert = certify(report_for(key, tmp_path))
    assert cert["verdict"] == CERTIFIED and parse(cert["margin"]["fraction"]) < 0
    assert check_certificate(cert)["verdict"] == CERTIFIED


def test_several_optimal_defenses(tmp_path) -> None:
    """ψ_max not proved unique: a violation at the exhibited optimum is still a counterexample."""
    key = "conj-hat-influence-general#19735567dc08"
    cert = certify(report_for(key, tmp_path))
    assert cert["unique"]["defense:known"] is False
    assert cert["verdict"] == CERTIFIED and check_certificate(cert)["verdict"] == CERTIFIED


def test_verdict_rule_on_non_unique_optima() -> None:
    ok, bad = (True, False, exact(1)), (True, False, exact(-1))
    assert verdict_of([ok], ["defense:known"], {"defense:known": False})[0] == NOT_CERTIFIED
    assert verdict_of([ok], ["defense:known"], {"defense:known": True})[0] == NOT_COUNTEREXAMPLE
    assert verdict_of([bad], ["defense:known"], {"defense:known": False})[0] == CERTIFIED
    # dependent tight rows: λ not unique, and the statement uses Θ_λ
    assert verdict_of([bad], ["lambda"], {"lambda": False})[0] == NOT_CERTIFIED
    assert verdict_of([ok], ["lambda"], {"lambda": False})[0] == NOT_CERTIFIED
    assert verdict_of([(True, True, exact(0))], [], {})[0] == CERTIFIED  # strict: 0 violates


def test_decimal_rendering() -> None:
    assert decimal(exact(-0.025)) == "-2.50000000000000e-2"
    assert decimal(parse("1/3"), 4) == "3.333e-1"
