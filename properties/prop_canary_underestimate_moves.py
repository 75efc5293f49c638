"""Canary: "underestimating εD still moves the defense away from π†" (εD < ε† ⇒ πD ≠ π†) — false
by Theorem 6 (πD = π† whenever εD < ε†).  Must be refuted.

Fidelity: a canary, on εD ∈ {0.5, 0.25}·ε†.  With εD within the tight-set
tolerance below ε† the tolerance-based defense does move (thm6-underestimate-within-tolerance).
"""

from __future__ import annotations

import numpy as np
from hypothesis import given
from rdverify.properties.prop_thm_common import all_hold, policy_psi
from rdverify.strategies import cases

from rdverify.core.occupancy import occupancy
from rdverify.suite.case import Case
from rdverify.suite.property import Kind, Property, register, vacuous
from rdverify.suite.runner import check_example, property_test

PROPERTY = register(
    Property(
        id="canary-underestimate-moves",
        claim="Theorem 6 (canary)",
        label="thm.underestimate_attack_param",
        statement="εD < ε† ⇒ πD ≠ π† (false: Theorem 6)",
        kind=Kind.CANARY,
        strategy=lambda: cases(defense="under"),
        check=lambda case, ctx: check(case, ctx),
        module=__name__,
    )
)


def check(case, ctx):
    if not case.epsilon_defense < case.epsilon:
        return vacuous("εD ≥ ε†")
    att = ctx.attack()
    dfn = ctx.defense()
    poisoned = att.poisoned_mdp
    dist = float(np.max(np.abs(policy_psi(poisoned, dfn) - occupancy(poisoned, case.target))))
    return all_hold({"πD ≠ π†": (dist - ctx.accuracy.verify(1.0), 0.0)}, {"psi_distance": dist})


@property_test(PROPERTY)
@given(PROPERTY.strategy())
def test_canary_underestimate_moves(case: Case) -> None:
    check_example(PROPERTY, case)
