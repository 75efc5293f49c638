"""Lemma 12 (lm.wost_case_utility.unkown): Lemma 8 for an unknown attack parameter (problem P5).

min { ρ^π(R) : A(R, π†, ε̃) = R̂, 0 < ε̃ ≤ εD } = ρ̂^π if Γ(π) ≥ 0 on Θ^ε, ε = min{εD, ε̂};
−∞ otherwise.

As Lemma 8 (prop_lemma08_worst_case) with Θ^ε, the attacks of plausible rewards run with ε̃ = ε,
πD the unknown-parameter defense (P2b, the case's εD), and R̄ counted as plausible only when it
is (ε† ≤ εD, or R̂ = R̄).  The strategy adds cases whose target is already optimal under R̄, so
that ε = ε̂ > ε† occurs.

Fidelity: as Lemma 8 (identities not asserted, plausibility certified), with
Θ^ε, ε = min{εD, ε̂}; degenerate tight pairs (λ = 0) built as for Lemma 8 (``on_degenerate``).

Tolerances: as Lemma 8; "R̂ = R̄" is a distance, ‖R̂ − R̄‖₂ ≤ ``distance_tolerance(R̄)``, or
the answer's certified accuracy where R̄ is not strictly feasible (``unchanged_rewards``; was
max|R̂ − R̄| ≤ the claim tolerance at max|R̄|, which caps it).
"""

from __future__ import annotations

from hypothesis import given
from hypothesis import strategies as st
from rdverify.properties.prop_lemma01_tightset import unchanged_rewards
from rdverify.properties.prop_lemma08_worst_case import check_worst_case
from rdverify.properties.prop_lemma11_tightset_unknown import unknown_epsilon
from rdverify.strategies.plausible import (
    alpha_extra,
    on_degenerate,
    optimal_target_cases,
    plausible_cases,
    policy_extras,
)

from rdverify.suite.case import Case
from rdverify.suite.property import Kind, Property, register
from rdverify.suite.runner import check_example, property_test


def check(case, ctx):
    eps, prefix = unknown_epsilon(case, ctx)
    att = ctx.attack()
    unchanged = unchanged_rewards(att, ctx)
    return check_worst_case(case, ctx, eps, lambda: ctx.defense(),
                            case.epsilon <= case.epsilon_defense or unchanged, prefix)


PROPERTY = register(
    Property(
        id="lemma12-worst-case",
        claim="Lemma 12",
        label="lm.wost_case_utility.unkown",
        statement="min over R with A(R, π†, ε̃) = R̂, ε̃ ≤ εD, of ρ^π is ρ̂^π if Γ(π) ≥ 0 on Θ^{min{εD, ε̂}}, "
        "else −∞",
        kind=Kind.CLAIM,
        strategy=lambda: st.one_of(plausible_cases(extra=policy_extras()),
                                   optimal_target_cases(defense="over",
                                                        extra=policy_extras(also=alpha_extra))),
        check=lambda case, ctx: on_degenerate(check)(case, ctx),
        module=__name__,
    )
)

@property_test(PROPERTY)
@given(PROPERTY.strategy())
def test_lemma12_worst_case(case: Case) -> None:
    check_example(PROPERTY, case)
