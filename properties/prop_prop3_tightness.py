"""Proposition 3 (prop.bandit.bound.unknown) is approached: Theorem 7's construction, εD ≥ ε†.

On ``bandit_construction_cases`` with εD ∈ {1, 1.5, 2}·ε† the unknown-parameter defense uses
ε = min{εD, ε̂} = the common gap (ε† when η > 0; εD when η = 0, Case 1), and the bound
max{|S|εD, ½Δ^{π†} + (2|S|−1)/2·ε†} as the Proposition 3 property computes it
(its ``check``, run here) exceeds Δ^{πD} by exactly S·gap/(k+1).  η is at least
20ε/μ₀² (then the ½Δ^{π†} term is the larger one) or 0.

Fidelity: a tightness check, not a claim: the Proposition 3 property's check in full on Theorem 7's
construction, plus the exact slack S·gap/(k+1), which holds for this family only.
"""

from __future__ import annotations

from hypothesis import given
from rdverify.properties import prop_prop3_special_unknown_bound
from rdverify.properties.prop_thm02_tightness import BOUND, attained
from rdverify.strategies.tightness import bandit_construction_cases, predicted_slack

from rdverify.suite.case import Case
from rdverify.suite.property import Kind, Property, register
from rdverify.suite.runner import check_example, property_test


def check(case, ctx):
    allowed = predicted_slack(case.mdp.n_states, case.extra["k"], case.extra["gap"])
    claim = prop_prop3_special_unknown_bound.check(case, ctx)
    return attained(claim, case, ctx, [BOUND], allowed, known=False)


PROPERTY = register(
    Property(
        id="prop3-bound-approached",
        claim="Proposition 3",
        label="prop.bandit.bound.unknown",
        statement="on Theorem 7's bandit construction with εD ≥ ε† Proposition 3's bound exceeds "
                  "Δ^{πD} by at most |S|·gap/(k+1)",
        kind=Kind.CLAIM,
        strategy=lambda: bandit_construction_cases(defense_factors=(1.0, 1.5, 2.0),
                                                   eta_factors=(0, 20, 100, 1000)),
        check=lambda case, ctx: check(case, ctx),
        conditional=True,
        module=__name__,
    )
)


@property_test(PROPERTY)
@given(PROPERTY.strategy())
def test_prop3_bound_approached(case: Case) -> None:
    check_example(PROPERTY, case)
