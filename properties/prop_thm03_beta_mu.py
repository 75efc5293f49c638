"""Theorem 3 (cor.attack_influence_a): if β^μ ≤ μ_min², the condition of Theorem 2 holds and
    Δ^{πD} ≤ max{Δ̂, (1+2x)/(2+x)·(Δ^{π†} + ε†) + (Δ̂ − ε†)},  x = β^μ/μ_min².

β^μ = max_{s,a} ‖μ^{π†} − μ^{π†{s;a}}‖∞ from Φ's state occupancies; μ_min = min_{π,s} μ^π(s) by one
MDP solve per state (``rdverify.core.influence``).  Both conclusions are checked: Γ(πD) ≥ Γ(π†) on
the defense's tight set (which contains Θ_λ), and the bound on R̄ and a Lemma-1 plausible R;
also the intermediate step of the proof, ζ/(1+ζ) ≤ (1+2x)/(2+x).  Generated on near-special
MDPs ((1−κ)·special + κ·dense, 2 states up to the profile's limits, 8 states and 4 actions under
ci), where the precondition is reached; special MDPs (β^μ = 0) are covered by Propositions 1–3.
Also the per-pair steps of the proof (``per_pair_bounds``): Γ(π†) ≤ β^μ − μ(s)², Γ(πD) − Γ(π†) ≥
μ(s)² − β^μ and max_π Γ(π) ≤ 2β^μ μ(s)/μ_min + μ(s)² (issue 15, item 7).
Fidelity: the claim in full, on near-special MDPs only — on general MDPs β^μ ≤ μ_min² is
almost never met (it needs transitions that barely depend on the action).
"""

from __future__ import annotations

import numpy as np
from hypothesis import given
from rdverify.properties.prop_thm_common import (
    CONDITION_TOLERANCE,
    all_hold,
    condition_gaps,
    influence_bound_checks,
    is_near_degenerate,
    policy_psi,
    same_target,
)
from rdverify.strategies.theorems import cone, near_special_cases

from rdverify.core.influence import beta_mu, max_alignment, mu_min
from rdverify.core.neighbour import alignment
from rdverify.core.tolerances import alignment_tolerance
from rdverify.suite.case import Case
from rdverify.suite.property import Kind, Property, register, vacuous
from rdverify.suite.runner import check_example, property_test

PROPERTY = register(
    Property(
        id="thm3-beta-mu-bound",
        claim="Theorem 3",
        label="cor.attack_influence_a",
        statement="β^μ ≤ μ_min² ⇒ Theorem 2's condition and "
                  "Δ^{πD} ≤ max{Δ̂, (1+2x)/(2+x)(Δ^{π†}+ε†) + Δ̂ − ε†}",
        kind=Kind.CLAIM,
        strategy=lambda: near_special_cases(extra=cone),
        check=lambda case, ctx: check(case, ctx),
        conditional=True,
        module=__name__,
    )
)


def per_pair_bounds(att, dfn, psi: np.ndarray, beta: float, mmin: float, accuracy) -> dict:
    """The per-pair steps of the proof (Appendix, proof of cor.attack_influence_a), in Γ's units:
    Γ_{s,a}(π†) ≤ β^μ − μ(s)² for every neighbour; on Θ, Γ(πD) − Γ(π†) ≥ μ(s)² − β^μ
    (Eq. cor.attack_influence_a.bound_zeta_denominator) and max_π Γ_{s,a}(π) ≤ 2β^μ μ(s)/μ_min + μ(s)²
    (the numerator's bound), μ(s) = μ^{π†}(s)."""
    nb = att.nb
    mu = nb.mu_target[[s for s, _ in nb.pairs]]
    tol = alignment_tolerance(accuracy, mu)
    g_t = alignment(nb, nb.psi_target)
    rows = dfn.tight_rows
    g_d = alignment(nb, psi)[rows]
    g_max = max_alignment(att.poisoned_mdp, nb, rows)
    return {
        "Γ(π†) ≤ β^μ − μ(s)² (every pair)": (float(np.min(beta - mu**2 - g_t + tol)), 0.0),
        "Γ(πD) − Γ(π†) ≥ μ(s)² − β^μ on Θ": (float(np.min(g_d - g_t[rows] - mu[rows]**2 + beta + tol[rows],
                                                           initial=np.inf)), 0.0),
        "max_π Γ(π) ≤ 2β^μ μ(s)/μ_min + μ(s)² on Θ": (
            float(np.min(2 * beta * mu[rows] / mmin + mu[rows]**2 - g_max + tol[rows], initial=np.inf)), 0.0),
    }


def check(case, ctx):
    att = ctx.attack()
    beta, mmin = beta_mu(att.nb), mu_min(case.mdp)
    values = {"beta_mu": beta, "mu_min": mmin, "mu_min_sq": mmin**2}
    if beta > mmin**2:
        return vacuous("β^μ > μ_min²", values)
    x = beta / mmin**2
    dfn = ctx.defense(known=True)
    if not same_target(att, dfn):
        return all_hold({"target recovered": (-1.0, 0.0)}, values)
    psi = policy_psi(att.poisoned_mdp, dfn)
    D = condition_gaps(att.nb, dfn.tight_rows, psi)
    checks = {"Γ(πD) ≥ Γ(π†) on Θ": (float(np.min(D, initial=np.inf)), CONDITION_TOLERANCE)}
    checks.update(per_pair_bounds(att, dfn, psi, beta, mmin, ctx.accuracy))
    more, vals, met = influence_bound_checks(
        case, ctx, att, dfn, case.epsilon, factor_cap=lambda: (1 + 2 * x) / (2 + x))
    checks.update(more)
    values.update(vals)
    values["x"] = x
    values["near_degenerate"] = is_near_degenerate(dfn, att, ctx.accuracy)
    branch = "β^μ = 0" if beta <= 1e-15 else "0 < β^μ ≤ μ_min²"
    if case.mdp.n_states > 4 or case.mdp.n_actions > 3:
        branch += ", S > 4 or A > 3"
    return all_hold(checks, values, branch)


@property_test(PROPERTY)
@given(PROPERTY.strategy())
def test_thm3_beta_mu_bound(case: Case) -> None:
    check_example(PROPERTY, case)
