"""Theorem 4 (prop.influence_impossibility): if some (s,a) ∈ Θ^{ε†} has Γ(πD) < Γ(π†), then for
every δ > 0 a plausible R̄ gives Δ^{πD} ≥ Δ^{π†} + δ.

The construction of the proof: R̄' = R̂ + α(ψ^{π†{s;a}} − ψ^{π†}) with α = δ/(Γ(π†) − Γ(πD)),
for the pair of Θ^{ε†} with the largest violation.  Checked, for the known-parameter πD of the
case's poisoned rewards: A(R̄', π†, ε†) = R̂ (certified from the pipeline's own attack of R̄':
R̂ feasible with the optimal value, ``plausibility_checks``) and Δ^{πD} ≥ Δ^{π†} + δ under R̄'.
Θ^{ε†} is the exact tight set (gap = ε† up to solver accuracy): a pair that is only tight up to
the defense's 1e-4 would not give a plausible R̄'.  The precondition needs Γ(π†) − Γ(πD) ≥ 1e-6:
smaller gaps make α = δ/gap astronomically large.  Generated on ``hub_cases`` (sparse MDPs
started in one state), where neighbours aligned with π† — the precondition — are common.

Fidelity: the theorem in full, with one substitution: given the construction, its inequality
Δ^{πD} ≥ Δ^{π†} + δ is Δ̂ ≥ 0, true by construction (π† is optimal under R̂), so what is asserted
is what can fail — the identity Δ^{πD} − Δ^{π†} = Δ̂ + δ (scores against Γ), ρ̂^{π†} = max_π ρ̂^π by
an exact MDP solve of R̂, and Δ̂ ≥ 0 for the pipeline's πD — next to the plausibility of R̄', the
theorem's substance.
"""

from __future__ import annotations

import numpy as np
from hypothesis import given
from hypothesis import strategies as st
from rdverify.properties.prop_thm_common import (
    all_hold,
    bound_tol,
    condition_gaps,
    exact_tight_rows,
    is_near_degenerate,
    plausibility_checks,
    policy_psi,
    same_target,
    scores,
)
from rdverify.strategies.theorems import hub_cases

from rdverify.core.occupancy import optimal_score
from rdverify.core.tolerances import score_tolerance
from rdverify.suite.case import Case
from rdverify.suite.property import Kind, Property, register, vacuous
from rdverify.suite.runner import check_example, property_test

MIN_GAP = 1e-6
"""Γ(π†) − Γ(πD) below this counts as a tie (not the theorem's strict precondition)."""

DELTAS = (1.0, 0.5, 2.0, 0.1)


def _delta(draw, mdp, target) -> dict:
    return {"delta": draw(st.sampled_from(DELTAS))}


PROPERTY = register(
    Property(
        id="thm4-influence-impossibility",
        claim="Theorem 4",
        label="prop.influence_impossibility",
        statement="if Γ(πD) < Γ(π†) at some (s,a) ∈ Θ^{ε†}: R̄' = R̂ + α(ψ^{π†{s;a}} − ψ^{π†}) is "
                  "plausible and Δ^{πD} ≥ Δ^{π†} + δ",
        kind=Kind.CLAIM,
        strategy=lambda: hub_cases(extra=_delta),
        check=lambda case, ctx: check(case, ctx),
        conditional=True,
        module=__name__,
        max_examples=90,  # the precondition holds in about 40% of hub MDPs; the guard needs 20
    )
)


def check(case, ctx):
    att = ctx.attack()
    dfn = ctx.defense(known=True)
    if not same_target(att, dfn):
        return all_hold({"target recovered": (-1.0, 0.0)})
    poisoned = att.poisoned_mdp
    psi = policy_psi(poisoned, dfn)
    theta = exact_tight_rows(att, ctx.accuracy)
    D = condition_gaps(att.nb, theta, psi)
    values = {"near_degenerate": is_near_degenerate(dfn, att, ctx.accuracy),
              "min_condition_gap": float(np.min(D, initial=np.inf))}
    if len(theta) == 0 or float(np.min(D)) > -MIN_GAP:
        return vacuous("Γ(πD) ≥ Γ(π†) on Θ^ε†", values)
    i = int(np.argmin(D))
    k, gap = int(theta[i]), -float(D[i])
    delta = float(case.extra["delta"])
    alpha = delta / gap
    R_new = att.poisoned + alpha * np.asarray(att.nb.phi[k]).reshape(att.poisoned.shape)
    q = scores(case.mdp.with_rewards(R_new), poisoned, case.target, dfn.policy)
    checks, more = plausibility_checks(ctx, R_new, att.poisoned, case.epsilon, np.array([k]), "A(R̄') = R̂")
    values.update(more)
    # Under R̄' = R̂ + αφ_k, Δ^{πD} − Δ^{π†} = Δ̂ + α(Γ_k(π†) − Γ_k(πD)) = Δ̂ + δ: the theorem's
    # inequality is Δ̂ ≥ 0 by construction.  Checked instead: that identity (scores of R̄' against
    # Γ — it fails if Γ or the construction is wrong) and Δ̂ ≥ 0 against an exact MDP solve of R̂
    # (π† optimal under R̂: fails if the recovered target or the scores are wrong)
    rho_opt_hat = optimal_score(poisoned)
    s_tol = score_tolerance(ctx.accuracy, poisoned.R)
    checks |= {
        # scores under R̄' and under R̂ (bound_tol), not the claim tolerance at max|R̄'|
        "Δ^πD − Δ^π† = Δ̂ + δ": (bound_tol(ctx.accuracy, R_new, poisoned.R, case.epsilon)
                                - abs(q["Delta_D"] - q["Delta_T"] - q["Delta_hat"] - delta), 0.0),
        "ρ̂^{π†} = max_π ρ̂^π": (s_tol - abs(q["rho_hat_T"] - rho_opt_hat), 0.0),
        "Δ̂ = ρ̂^{π†} − ρ̂^{πD} ≥ 0": (q["Delta_hat"], s_tol),
    }
    values.update(q)
    values.update({"pair": list(att.nb.pairs[k]), "alpha": alpha, "delta": delta, "gamma_gap": gap})
    return all_hold(checks, values, "Γ(πD) < Γ(π†) somewhere on Θ^ε†")


@property_test(PROPERTY)
@given(PROPERTY.strategy())
def test_thm4_influence_impossibility(case: Case) -> None:
    check_example(PROPERTY, case)
