"""Canary (erratum of Proposition 1, lm.bandit.defense.character): "in both cases ρ̄^{πD} = ρ̂^{πD}"
read for P2b with εD < ε† — false.  Must be refuted.

For εD < ε† the P2b defense is π† (Theorem 6), and in a special MDP Γ_{s,a}(π†) = −μ(s)² (β^μ = 0),
so with R̄ = R̂ + Σ_k λ_k φ_k (the attack's KKT conditions) ρ̄^{πD} − ρ̂^{πD} = −Σ_k λ_k μ(s_k)² < 0
whenever the attack changed anything.  The check also records that identity
(``identity_residual``).  The proposition holds as the paper proves it — for P2a, and for P2b
with εD ≥ ε† (Theorem 5's setting): ``prop1-special-defense`` checks those.

Fidelity: a canary; the refutation is the statement.  Vacuous where the attack changed nothing.
"""

from __future__ import annotations

import numpy as np
from hypothesis import given
from rdverify.properties.prop_thm_common import all_hold, policy_psi, same_target
from rdverify.strategies.theorems import special_cases

from rdverify.core.tolerances import score_tolerance
from rdverify.suite.case import Case
from rdverify.suite.property import Kind, Property, register, vacuous
from rdverify.suite.runner import check_example, property_test

PROPERTY = register(
    Property(
        id="canary-prop1-p2b-underestimate",
        claim="Proposition 1 (canary)",
        label="lm.bandit.defense.character",
        statement="special MDPs, P2b with εD < ε†: ρ̄^{πD} = ρ̂^{πD} (false: ρ̄ − ρ̂ = −Σλμ(s)²; erratum)",
        kind=Kind.CANARY,
        strategy=lambda: special_cases(defense="under"),
        check=lambda case, ctx: check(case, ctx),
        module=__name__,
    )
)


def check(case, ctx):
    att = ctx.attack()
    if float(np.max(np.abs(att.poisoned - case.mdp.R))) <= ctx.accuracy.verify(case.mdp.scale):
        return vacuous("R̄ = R̂")
    dfn = ctx.defense()
    if not same_target(att, dfn):
        return all_hold({"target recovered": (-1.0, 0.0)})
    poisoned = att.poisoned_mdp
    psi = policy_psi(poisoned, dfn)
    diff = float(np.sum(psi * case.mdp.R)) - float(np.sum(psi * poisoned.R))
    mu = att.nb.mu_target[[s for s, _ in att.nb.pairs]]
    predicted = -float(np.maximum(att.duals, 0.0) @ mu**2)
    tol = score_tolerance(ctx.accuracy, case.mdp.R)
    return all_hold({"ρ̄^{πD} = ρ̂^{πD}": (tol - abs(diff), 0.0)},
                    {"rho_bar_minus_rho_hat": diff, "minus_sum_lambda_mu2": predicted,
                     "identity_residual": diff - predicted})


@property_test(PROPERTY)
@given(PROPERTY.strategy())
def test_canary_prop1_p2b_underestimate(case: Case) -> None:
    check_example(PROPERTY, case)
