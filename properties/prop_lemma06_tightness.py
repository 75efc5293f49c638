"""Lemma 6 (lemma.fraction.bound) is approached: ‖μ^π − μ^{π†}‖∞ · μ_min / β^μ → 1.

On ``rdverify.strategies.tightness.fraction_bound_cases`` (two actions, action 1 moves κ of the
mass to state 0, π† = 0 and π = 1 everywhere) the Lemma 6 property's own check is run (it must
hold) and the relative slack (β^μ − μ_min·‖μ^π − μ^{π†}‖∞)/β^μ must be ≤ 2κ: the bound is within
a factor 1 − 2κ of attained, so an overstated μ_min or an understated β^μ (e.g. a maximum over
fewer neighbours) by more than 2κ is a violation.

Fidelity: a tightness check, not a claim: the Lemma 6 property's check in full on these instances,
plus the slack bound 2κ, which holds for this family only.
"""

from __future__ import annotations

from hypothesis import given
from rdverify.properties import prop_lemma06_fraction_bound
from rdverify.properties.prop_thm_common import all_hold
from rdverify.strategies.tightness import fraction_bound_cases

from rdverify.core.tolerances import LINEAR_ALGEBRA_TOLERANCE
from rdverify.suite.case import Case
from rdverify.suite.property import Kind, Property, Verdict, register
from rdverify.suite.runner import check_example, property_test


def check(case, ctx):
    claim = prop_lemma06_fraction_bound.check(case, ctx)
    if claim.verdict is not Verdict.PASS:
        return claim
    v = claim.values
    relative = (v["beta_mu"] - v["mu_min"] * v["mu_difference"]) / v["beta_mu"]
    allowed = 2 * case.extra["kappa"]
    tol = LINEAR_ALGEBRA_TOLERANCE / (1.0 - case.mdp.gamma) / v["beta_mu"]
    values = {**v, "relative_slack": relative, "allowed_slack": allowed}
    checks = {"the claim holds": (claim.margin, 0.0),
              f"relative slack ≤ 2κ = {allowed:g}": (allowed - relative, tol)}
    return all_hold(checks, values, f"κ = {case.extra['kappa']:g}")


PROPERTY = register(
    Property(
        id="lemma6-bound-approached",
        claim="Lemma 6",
        label="lemma.fraction.bound",
        statement="on near-action-independent MDPs ‖μ^π − μ^{π†}‖∞·μ_min ≥ (1 − 2κ)·β^μ: Lemma 6 "
                  "is approached as κ → 0",
        kind=Kind.CLAIM,
        strategy=lambda: fraction_bound_cases(),
        check=lambda case, ctx: check(case, ctx),
        module=__name__,
    )
)


@property_test(PROPERTY)
@given(PROPERTY.strategy())
def test_lemma6_bound_approached(case: Case) -> None:
    check_example(PROPERTY, case)
