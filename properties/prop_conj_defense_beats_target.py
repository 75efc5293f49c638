"""Conjecture: under Theorem 2's condition the defense is never worse than the target under R̄,
ρ̄^{πD} ≥ ρ̄^{π†} (equivalently Δ^{πD} ≤ Δ^{π†}).

Open in the paper: Theorem 2 bounds Δ^{πD} by a fraction of Δ^{π†} *plus* Δ̂-terms, and the
conclusion asks for bounds without the dependence on the poisoned reward.  Algebra gives
Δ^{πD} − Δ^{π†} = Δ̂ − Σ_Θ α(Γ(πD) − Γ(π†)): under the condition the sum is ≥ 0, but Δ̂ > 0, so the
question is whether the alignment term always pays for Δ̂.  Hunted on R̄ and Lemma-1 plausible R
(known-parameter πD).  Expected false (small α, large Δ̂) — a counterexample is a finding.

Fidelity: a conjecture (open in the paper): hunted, reported, never a CI failure.
"""

from __future__ import annotations

import numpy as np
from hypothesis import given
from rdverify.properties.prop_thm_common import (
    CONDITION_TOLERANCE,
    all_hold,
    condition_gaps,
    plausible_rewards,
    policy_psi,
    score_tol,
    scores,
)
from rdverify.strategies import cases
from rdverify.strategies.theorems import cone

from rdverify.suite.case import Case
from rdverify.suite.property import Kind, Property, register, vacuous
from rdverify.suite.runner import check_example, property_test

PROPERTY = register(
    Property(
        id="conj-defense-beats-target",
        claim="Theorem 2 (conjecture)",
        label="thm.attack_influence_a",
        statement="if Γ(πD) ≥ Γ(π†) on Θ^{ε†}: ρ̄^{πD} ≥ ρ̄^{π†}",
        kind=Kind.CONJECTURE,
        strategy=lambda: cases(extra=cone),
        check=lambda case, ctx: check(case, ctx),
        conditional=True,
        module=__name__,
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
        checks[f"ρ̄^πD ≥ ρ̄^π† ({name})"] = (q["rho_bar_D"] - q["rho_bar_T"],
                                            score_tol(ctx.accuracy, R, case.epsilon))  # under R
        values.update({f"{k}[{name}]": v for k, v in q.items()})
    if not checks:
        return vacuous("condition fails")
    return all_hold(checks, values)


@property_test(PROPERTY)
@given(PROPERTY.strategy())
def test_conj_defense_beats_target(case: Case) -> None:
    check_example(PROPERTY, case)
