"""Canary: "the target's poisoned score certifies its true score" (ρ̄^{π†} ≥ ρ̂^{π†}) — false.

Theorem 1 certifies ρ̄^{πD} ≥ ρ̂^{πD} for the *defense* policy; for π† the attack
lowers the true score below the poisoned one whenever it changes anything.

Fidelity: a canary: its refutation is the statement (only πD is certified).

Tolerance: that of Theorem 1's ρ̄ ≥ ρ̂ on R̄ (``certificate_tol``: ρ̄ − ρ̂ = Σ λ_k Γ_k + ⟨ψ, r⟩,
never above the claim tolerance it replaced), so the canary is refuted by the check the theorem
passes.
"""

from __future__ import annotations

import numpy as np
from hypothesis import given
from rdverify.properties.prop_thm_common import certificate_tol
from rdverify.strategies import cases

from rdverify.core.occupancy import score
from rdverify.suite.case import Case
from rdverify.suite.property import Kind, Property, holds, register
from rdverify.suite.runner import check_example, property_test

PROPERTY = register(
    Property(
        id="canary-target-certifies",
        claim="Theorem 1 (canary)",
        label="thm.defense_optimization.known_epsilon",
        statement="ρ̄^{π†} ≥ ρ̂^{π†} (false: only πD is certified)",
        kind=Kind.CANARY,
        strategy=lambda: cases(),
        check=lambda case, ctx: check(case, ctx),
        module=__name__,
    )
)


def check(case, ctx):
    att = ctx.attack()
    true_score = score(case.mdp, case.target)
    poisoned_score = score(att.poisoned_mdp, case.target)
    # the units of Theorem 1's certificate it mirrors: ρ̄ − ρ̂ = Σ λ_k Γ_k(π†) + ⟨ψ^{π†}, r⟩
    tol = certificate_tol(ctx.accuracy, att, case.mdp.R, np.maximum(att.duals, 0.0), case.epsilon)
    return holds(true_score - poisoned_score, tol,
                 {"rho_bar_target": true_score, "rho_hat_target": poisoned_score, "tolerance": tol})


@property_test(PROPERTY)
@given(PROPERTY.strategy())
def test_canary_target_certifies(case: Case) -> None:
    check_example(PROPERTY, case)
