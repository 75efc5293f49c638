"""Proposition 3 (prop.bandit.bound.unknown — unlabelled in the paper): special MDPs, εD ≥ ε†:
    Δ^{πD} ≤ max{|S|εD, ½Δ^{π†} + (2|S|−1)/2·ε†}.

Checked for each pipeline's unknown-parameter πD with finite εD ∈ {1, 1.5, 2}·ε† (a drawn
εD = ∞, which makes the bound vacuous, becomes 2ε†), on R̄, a Lemma-1 plausible R, and an
unpoisoned R̄ := A(R0) (the proof's Case 1, where the |S|εD term is needed).

Fidelity: the proposition in full for finite εD (εD = ∞ makes the bound vacuous).
"""

from __future__ import annotations

import math
from dataclasses import replace

from hypothesis import given
from rdverify.properties.prop_prop1_special_defense import is_special
from rdverify.properties.prop_prop2_special_known_bound import poisoned_for, special_bound_checks
from rdverify.properties.prop_thm_common import all_hold, same_target
from rdverify.strategies.theorems import cone, special_cases, unpoisoned_flag, with_extras

from rdverify.suite.case import Case
from rdverify.suite.property import Kind, Property, register, vacuous
from rdverify.suite.runner import check_example, property_test


def finite(case: Case) -> Case:
    """εD = ∞ makes the bound vacuous: use εD = 2ε† instead."""
    return replace(case, epsilon_defense=2 * case.epsilon) if math.isinf(case.epsilon_defense) else case


PROPERTY = register(
    Property(
        id="prop3-special-unknown-bound",
        claim="Proposition 3",
        label="prop.bandit.bound.unknown",
        statement="special MDPs, εD ≥ ε†: Δ^{πD} ≤ max{|S|εD, ½Δ^{π†} + (2|S|−1)/2·ε†}",
        kind=Kind.CLAIM,
        strategy=lambda: special_cases(defense="over", extra=with_extras(cone, unpoisoned_flag)).map(finite),
        check=lambda case, ctx: check(case, ctx),
        conditional=True,
        module=__name__,
    )
)


def check(case, ctx):
    if not is_special(case.mdp):
        return vacuous("transitions depend on the action")
    if math.isinf(case.epsilon_defense) or case.epsilon_defense < case.epsilon:
        return vacuous("εD = ∞ (bound vacuous)" if math.isinf(case.epsilon_defense) else "εD < ε†")
    case, att = poisoned_for(case, ctx)
    dfn = ctx.defense(poisoned=att.poisoned_mdp)
    if not same_target(att, dfn):
        return all_hold({"target recovered": (-1.0, 0.0)})
    checks, values = special_bound_checks(case, ctx, att, dfn, case.epsilon_defense)
    return all_hold(checks, values, "R̄ = R̂" if case.extra.get("unpoisoned") else "R̄ as drawn")


@property_test(PROPERTY)
@given(PROPERTY.strategy())
def test_prop3_special_unknown_bound(case: Case) -> None:
    check_example(PROPERTY, case)
