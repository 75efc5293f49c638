"""Canary: "Theorem 2's bound holds without its condition" — false by Theorem 4.

The bound of Eq. thm_attack_influence with ζ/(1+ζ) from ``zeta_factor`` (1 where Γ(πD) ≤ Γ(π†)),
on R̄ and on Lemma-1 plausible rewards, whether or not Γ(πD) ≥ Γ(π†) on Θ; must be refuted.

Fidelity: a canary: its refutation is the statement (by Theorem 4).
"""

from __future__ import annotations

from hypothesis import given
from rdverify.properties.prop_thm_common import (
    all_hold,
    bound_tol,
    hat_error,
    plausible_rewards,
    policy_psi,
    scores,
    theorem2_bound,
)
from rdverify.strategies.theorems import cone, hub_cases

from rdverify.suite.case import Case
from rdverify.suite.property import Kind, Property, register
from rdverify.suite.runner import check_example, property_test

PROPERTY = register(
    Property(
        id="canary-thm2-without-condition",
        claim="Theorem 2 (canary)",
        label="thm.attack_influence_a",
        statement="Δ^{πD} ≤ max{Δ̂, ζ/(1+ζ)(Δ^{π†}+ε†) + Δ̂ − ε†} without Γ(πD) ≥ Γ(π†) (false: Theorem 4)",
        kind=Kind.CANARY,
        strategy=lambda: hub_cases(extra=cone),
        check=lambda case, ctx: check(case, ctx),
        module=__name__,
        max_examples=400,  # refuted within ~240 random examples on 99% of streams (measured)
    )
)


def check(case, ctx):
    att = ctx.attack()
    dfn = ctx.defense(known=True)
    psi = policy_psi(att.poisoned_mdp, dfn)
    checks, values = {}, {}
    for name, (R, rows) in plausible_rewards(case, att, ctx.accuracy).items():
        q = scores(case.mdp.with_rewards(R), att.poisoned_mdp, case.target, dfn.policy)
        bound, factor, branch = theorem2_bound(att.poisoned_mdp, att.nb, rows, psi, case.epsilon, q)
        checks[f"Δ^πD ≤ bound ({name})"] = (bound - q["Delta_D"],
                                                bound_tol(ctx.accuracy, R, att.poisoned, case.epsilon,
                                                          hat_error(att, att.nb.psi_target - psi)))
        values.update({f"{k}[{name}]": v for k, v in q.items()})
        values[f"zeta_factor[{name}]"] = factor
    return all_hold(checks, values)


@property_test(PROPERTY)
@given(PROPERTY.strategy())
def test_canary_thm2_without_condition(case: Case) -> None:
    check_example(PROPERTY, case)
