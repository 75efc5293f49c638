"""Differential, the defense LP P3 (Theorems 1 and 5): every defense backend attains the same optimum.

LP optima need not be unique (docs/design.md), so the pipelines may return different πD; the optimal
value ⟨ψ_max, R̂⟩ = ρ̂^{πD} must agree.  All pipelines defend the *same* poisoned MDP (the
primary pipeline's R̂), so that only the defense differs, in both modes: known ε† (P2a) and
unknown with the case's εD (P2b) — solved once when the two LPs coincide
(min{εD, ε̂} = ε†).  Each pipeline's objective is also re-evaluated from its own πD as ρ̂^{πD} = ⟨ψ^{πD}, R̂⟩.

Fidelity: the optimal values only: LP optima need not be unique, so the policies are
not compared; that each value is *the* optimum is checked against an independent solve and a
dual certificate by thm1-defense-known and thm5-overestimate (prop_p2_reference).

Tolerances: relative to R̂'s range (``ctx.score_tol``); twice it between two pipelines' answers;
never above the claim tolerance it replaced.
"""

from __future__ import annotations

import numpy as np
from hypothesis import given
from rdverify.strategies import cases

from rdverify.core.neighbour import score_gaps
from rdverify.core.occupancy import score
from rdverify.suite.case import Case
from rdverify.suite.property import Kind, Property, holds, register
from rdverify.suite.runner import PRIMARY, check_example, pipelines_under_test, property_test


def check(case, ctx):
    att = ctx.attack(pipeline=PRIMARY)
    poisoned = att.poisoned_mdp
    # scores under R̂ in R̂'s range units: an answer's objective against its own πD's exact score
    # once; two pipelines' answers against each other twice (triangle inequality)
    tol, tol2 = ctx.score_tol(poisoned.R), ctx.score_tol(poisoned.R, answers=2)
    slacks: dict[str, float] = {}
    # P2b's LP is P2a's when min{εD, ε̂} = ε† (same ε, same Θ): then solve it once
    eps_unknown = min(case.epsilon_defense, float(np.min(score_gaps(att.nb, att.poisoned))))
    same = abs(eps_unknown - case.epsilon) <= ctx.accuracy.verify(poisoned.scale)
    values: dict = {"unknown_mode_is_known_mode": same}
    for mode, known in (("known", True),) + (() if same else (("unknown", False),)):
        base = ctx.defense(poisoned=poisoned, known=known, pipeline=PRIMARY)
        values[f"objective_{mode}_{PRIMARY}"] = base.objective
        for pipe in (PRIMARY, *pipelines_under_test()):
            d = base if pipe == PRIMARY else ctx.defense(poisoned=poisoned, known=known, pipeline=pipe)
            rho = score(poisoned, d.policy)
            values[f"objective_{mode}_{pipe}"] = d.objective
            values[f"rho_hat_piD_{mode}_{pipe}"] = rho
            slacks[f"ρ̂^πD = objective ({mode}, {pipe})"] = tol - abs(rho - d.objective)
            if pipe != PRIMARY:
                slacks[f"objective ({mode}, {pipe} vs {PRIMARY})"] = tol2 - abs(d.objective - base.objective)
                values[f"tight_set_agrees_{mode}_{pipe}"] = list(d.tight_rows) == list(base.tight_rows)
    worst = min(slacks, key=lambda k: slacks[k])
    values.update({"tightest": worst, "tolerance": tol, "tolerance_two_answers": tol2})
    branch = "εD = ∞" if case.epsilon_defense == float("inf") else "εD finite"
    return holds(slacks[worst], 0.0, values, branch)


PROPERTY = register(
    Property(
        id="diff-defense-objective",
        claim="Theorem 1 / Theorem 5 (P3)",
        label="thm.defense_optimization.known_epsilon",
        statement="every checked defense backend attains the same optimal value ρ̂^{πD} of P3 on the same R̂ "
        "(known and unknown ε)",
        kind=Kind.DIFFERENTIAL,
        strategy=lambda: cases(target="any"),
        check=lambda case, ctx: check(case, ctx),
        module=__name__,
        pipelines="one",
    )
)

@property_test(PROPERTY)
@given(PROPERTY.strategy())
def test_diff_defense_objective(case: Case) -> None:
    check_example(PROPERTY, case)
