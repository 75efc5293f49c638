"""Theorem 6 (thm.underestimate_attack_param): ε† > εD ⇒ π† is the unique solution of P2b, so
πD = π† and Δ^{πD} = Δ^{π†}.

Checked on each pipeline's unknown-parameter πD with εD ∈ {0.5, 0.25}·ε†: the tight set Θ^ε
(ε = min{εD, ε̂} = εD) is empty, ψ^{πD} = ψ^{π†} (occupancy units, solver accuracy) and the two
influences agree under R̄.
"""

from __future__ import annotations

import numpy as np
from hypothesis import given
from rdverify.properties.prop_thm_common import all_hold, policy_psi, same_target, scores
from rdverify.strategies import cases

from rdverify.core.occupancy import occupancy
from rdverify.suite.case import Case
from rdverify.suite.property import Kind, Property, register, vacuous
from rdverify.suite.runner import check_example, property_test

PROPERTY = register(
    Property(
        id="thm6-underestimate",
        claim="Theorem 6",
        label="thm.underestimate_attack_param",
        statement="ε† > εD ⇒ πD = π† and Δ^{πD} = Δ^{π†}",
        kind=Kind.CLAIM,
        strategy=lambda: cases(target="any", defense="under"),
        check=lambda case, ctx: check(case, ctx),
        conditional=True,
        module=__name__,
    )
)


def check(case, ctx):
    if not case.epsilon > case.epsilon_defense:
        return vacuous("εD ≥ ε†")
    att = ctx.attack()
    dfn = ctx.defense()
    if not same_target(att, dfn):
        return all_hold({"target recovered": (-1.0, 0.0)})
    poisoned = att.poisoned_mdp
    dist = float(np.max(np.abs(policy_psi(poisoned, dfn) - occupancy(poisoned, case.target))))
    q = scores(case.mdp, poisoned, case.target, dfn.policy)
    checks = {
        "Θ^ε = ∅": (-float(len(dfn.tight_rows)), 0.0),
        "πD = π†": (ctx.accuracy.verify(1.0) - dist, 0.0),
        "Δ^πD = Δ^π†": (ctx.claim_tol - abs(q["Delta_D"] - q["Delta_T"]), 0.0),
    }
    return all_hold(checks, {**q, "psi_distance": dist, "epsilon_used": dfn.epsilon}, "εD < ε†")


@property_test(PROPERTY)
@given(PROPERTY.strategy())
def test_thm6_underestimate(case: Case) -> None:
    check_example(PROPERTY, case)
