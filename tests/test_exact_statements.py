"""Every exact statement on generated instances: claims are never certified counterexamples,
and the canaries' and conjectures' float violations are certified (issue 11, item 4)."""

from __future__ import annotations

import pytest
from hypothesis import HealthCheck, Phase, given, settings

from rdverify.campaign.reports import write_report
from rdverify.core.io import read_json
from rdverify.core.tolerances import DEFAULT
from rdverify.exact.certificate import certify
from rdverify.exact.check import CERTIFIED, check_certificate
from rdverify.exact.statements import STATEMENTS
from rdverify.suite.property import Kind, Verdict, all_properties
from rdverify.suite.runner import Failure, evaluate

EXAMPLES = 3


@pytest.mark.parametrize("prop_id", sorted(STATEMENTS))
def test_exact_statement_agrees_with_the_float_check(prop_id, tmp_path) -> None:
    prop = all_properties()[prop_id]

    @settings(
        max_examples=EXAMPLES,
        deadline=None,
        derandomize=True,
        database=None,
        phases=[Phase.generate],
        suppress_health_check=list(HealthCheck),
    )
    @given(prop.strategy())
    def run(case) -> None:
        outs = evaluate(prop, case, DEFAULT, ["piqp+scipy"])
        cert = certify(read_json(write_report(Failure(prop, case, outs), tmp_path)))
        assert check_certificate(cert)["verdict"] == cert["verdict"]
        if prop.kind in (Kind.CLAIM, Kind.DIFFERENTIAL):
            assert cert["verdict"] != CERTIFIED, f"{prop_id}: exact counterexample {cert['margin']}"
        elif outs[0].verdict == Verdict.VIOLATION:
            assert cert["verdict"] == CERTIFIED, cert.get("reason")

    run()


def test_the_required_claims_have_exact_statements() -> None:
    required = {
        "thm1-defense-known",
        "thm2-influence-bound",
        "thm3-beta-mu-bound",
        "thm4-influence-impossibility",
        "thm5-overestimate",
        "thm5-case-poisoned",
        "thm5-case-unpoisoned-below",
        "thm5-case-unpoisoned-above",
        "thm6-underestimate",
        "thm7-bandit-impossibility",
        "prop1-special-defense",
        "prop2-special-known-bound",
        "prop3-special-unknown-bound",
        "lemma1-cone-sufficient",
        "lemma1-cone-necessary",
        "lemma8-worst-case",
        "lemma11-cone-sufficient",
        "lemma11-cone-necessary",
        "lemma12-worst-case",
    }
    props = all_properties()
    required |= {p for p, prop in props.items() if prop.kind in (Kind.CANARY, Kind.CONJECTURE)}
    assert required <= set(STATEMENTS)
