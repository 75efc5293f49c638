"""Theorem 2 (thm.attack_influence_a): the attack-influence bound of the known-parameter defense.

If Γ(πD) ≥ Γ(π†) on Θ^{ε†} (Eq. attack_influence_condition), then
    Δ^{πD} ≤ max{Δ̂, ζ/(1+ζ)·(Δ^{π†} + ε†) + (Δ̂ − ε†)},
ζ = max_{(s,a) ∈ Θ, π det.} (Γ(π) − Γ(πD)) / (Γ(πD) − Γ(π†)); ζ = 0 if Θ = ∅; ζ = ∞ (factor 1)
if some denominator is 0 (Remark zeta_infinity).

ζ is exact: max over deterministic π of Γ_{s,a}(π) is an MDP solve with reward Φ's row
(``rdverify.core.influence.zeta_factor``, continuous at the denominator → 0).  Θ is the tight set
R̄ − R̂ actually lives on: the attack's Θ_λ for R̄, the support of α for a Lemma-1 plausible R
(the proof uses only pairs with α > 0; a smaller Θ weakens the condition and lowers ζ, so this is
the strongest form).  The Outcome's branch is R̄'s: Θ empty / ζ finite / ζ = ∞.

Fidelity: the theorem in full, and the step Eq. proof.attack_influence_a.1 of its proof
(``influence_bound_checks``), in all three branches.  The ζ = ∞ branch (a tie Γ(πD) = Γ(π†) on
Θ, factor 1) does not occur in random MDPs; ``zeta_infinity_cases`` builds hub MDPs where π† is
feasible for the defense's LP, so πD = π† and the tie holds on all of Θ.
"""

from __future__ import annotations

from hypothesis import given
from hypothesis import strategies as st
from rdverify.properties.prop_thm_common import (
    all_hold,
    influence_bound_checks,
    is_near_degenerate,
    same_target,
)
from rdverify.strategies import cases
from rdverify.strategies.theorems import cone, zeta_infinity_cases

from rdverify.suite.case import Case
from rdverify.suite.property import Kind, Property, register, vacuous
from rdverify.suite.runner import check_example, property_test

PROPERTY = register(
    Property(
        id="thm2-influence-bound",
        claim="Theorem 2",
        label="thm.attack_influence_a",
        statement="if Γ(πD) ≥ Γ(π†) on Θ^{ε†}: Δ^{πD} ≤ max{Δ̂, ζ/(1+ζ)(Δ^{π†}+ε†) + Δ̂ − ε†}",
        kind=Kind.CLAIM,
        strategy=lambda: st.one_of(cases(extra=cone), cases(target="any", extra=cone),
                                   zeta_infinity_cases(extra=cone)),
        check=lambda case, ctx: check(case, ctx),
        conditional=True,
        max_examples=150,  # a third from zeta_infinity_cases: ζ = ∞ in ≥ 20 outcomes (measured)
        module=__name__,
    )
)


def check(case, ctx):
    att = ctx.attack()
    dfn = ctx.defense(known=True)
    if not same_target(att, dfn):
        return all_hold({"target recovered": (-1.0, 0.0)})
    checks, values, met = influence_bound_checks(case, ctx, att, dfn, case.epsilon)
    values["near_degenerate"] = is_near_degenerate(dfn, att, ctx.accuracy)
    if not met:
        return vacuous("condition fails", values)
    return all_hold(checks, values, values.get("branch[R̄]", "condition fails (R̄)"))


@property_test(PROPERTY)
@given(PROPERTY.strategy())
def test_thm2_influence_bound(case: Case) -> None:
    check_example(PROPERTY, case)
