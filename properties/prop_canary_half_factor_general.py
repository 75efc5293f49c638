"""Canary: "the special-MDP factor ½ holds in general MDPs under Theorem 2's condition":
    Δ^{πD} ≤ max{Δ̂, ½(Δ^{π†}+ε†) + Δ̂ − ε†}  whenever Γ(πD) ≥ Γ(π†) on Θ — false in general.

In a special MDP ζ = 1 exactly (N = D = μ(s)²); in a general one ζ_k = N_k/D_k > 1 happens, and a
plausible R with a large coefficient on that pair makes the factor ζ/(1+ζ) > ½ tight.  Checked on
R̄ and Lemma-1 plausible rewards meeting the condition; must be refuted.

Fidelity: a canary: its refutation is the statement (ζ/(1+ζ) > ½ happens in general MDPs).
"""

from __future__ import annotations

import numpy as np
from hypothesis import given
from hypothesis import strategies as st
from rdverify.properties.prop_thm_common import (
    CONDITION_TOLERANCE,
    all_hold,
    bound_tol,
    condition_gaps,
    hat_error,
    plausible_rewards,
    policy_psi,
    scores,
)
from rdverify.strategies import cases
from rdverify.strategies.theorems import cone

from rdverify.suite.case import Case
from rdverify.suite.property import Kind, Property, register, vacuous
from rdverify.suite.runner import check_example, property_test

PROPERTY = register(
    Property(
        id="canary-half-factor-general",
        claim="Theorem 2 (canary)",
        label="thm.attack_influence_a",
        statement="under Theorem 2's condition, Δ^{πD} ≤ max{Δ̂, ½(Δ^{π†}+ε†) + Δ̂ − ε†} in general MDPs "
                  "(false: only special MDPs have factor ½)",
        kind=Kind.CANARY,
        strategy=lambda: st.one_of(cases(family="dense", extra=cone), cases(family="sparse", extra=cone)),
        check=lambda case, ctx: check(case, ctx),
        module=__name__,
        # counterexamples need ζ_k > 1 and a large cone coefficient on that pair: about 1 in
        # 80 generated cases; 60 examples found one under Hypothesis 6.155 but not under 6.173
        max_examples=400,
    )
)


def check(case, ctx):
    att = ctx.attack()
    dfn = ctx.defense(known=True)
    psi = policy_psi(att.poisoned_mdp, dfn)
    checks, values = {}, {}
    for name, (R, rows) in plausible_rewards(case, att, ctx.accuracy).items():
        D = condition_gaps(att.nb, rows, psi)
        if len(rows) and float(np.min(D)) < -CONDITION_TOLERANCE:
            continue
        q = scores(case.mdp.with_rewards(R), att.poisoned_mdp, case.target, dfn.policy)
        dh = q["Delta_hat"]
        bound = max(dh, 0.5 * (q["Delta_T"] + case.epsilon) + dh - case.epsilon)
        checks[f"Δ^πD ≤ ½-bound ({name})"] = (bound - q["Delta_D"],
                                                   bound_tol(ctx.accuracy, R, att.poisoned, case.epsilon,
                                                             hat_error(att, att.nb.psi_target - psi)))
        values.update({f"{k}[{name}]": v for k, v in q.items()})
    if not checks:
        return vacuous("condition fails")
    return all_hold(checks, values)


@property_test(PROPERTY)
@given(PROPERTY.strategy())
def test_canary_half_factor_general(case: Case) -> None:
    check_example(PROPERTY, case)
