"""Theorem 1 (thm.defense_optimization.known_epsilon): the known-parameter defense.

P3 with ε = ε† is feasible; πD from ψ_max (Eq. 6) solves P2a; ρ̄^{πD} ≥ ρ̂^{πD}; Γ(πD) ≥ 0 on Θ^{ε†}.

Checked on every pipeline's own πD (``ctx.defense(known=True)``):

* feasibility: ψ^{πD} satisfies the Bellman flow and Γ_{s,a}(πD) ≥ 0 on the defense's tight set;
* optimality against random feasible occupancies: the occupancy of a random stochastic policy,
  of Lemma 9's policy that never agrees with π†, and mixtures of those with ψ^{πD} (the feasible
  set is convex); every candidate feasible for P3 must have ρ̂ ≤ ρ̂^{πD}.  By Lemma 8 a candidate
  that is infeasible has worst case −∞, so this covers P2a's objective;
* the certificate ρ̄^{πD} ≥ ρ̂^{πD} on the true R̄ and on a plausible R = R̂ + Σ_Θ α φ (Lemma 1);
* Γ(πD) ≥ 0 on Θ_λ (the attack's active set) and on Θ^{ε†} up to solver accuracy.

When the defense's 1e-4 tight set differs from Θ_λ the example is near-degenerate: P3 then
constrains more pairs than P2a needs, and a candidate feasible for P2a but not for P3 may beat
πD (the price of the tolerance, recorded as ``tolerance_cost``, not a violation of Theorem 1).
"""

from __future__ import annotations

import numpy as np
from hypothesis import given
from rdverify.properties.prop_thm_common import (
    active_rows,
    all_hold,
    cone_rewards,
    exact_tight_rows,
    is_near_degenerate,
    policy_psi,
    same_target,
)
from rdverify.strategies import cases
from rdverify.strategies.theorems import cone, policy_weights, weights_policy, with_extras

from rdverify.core.neighbour import alignment
from rdverify.core.occupancy import flow_matrix, occupancy
from rdverify.suite.case import Case
from rdverify.suite.property import Kind, Property, register
from rdverify.suite.runner import check_example, property_test

PROPERTY = register(
    Property(
        id="thm1-defense-known",
        claim="Theorem 1",
        label="thm.defense_optimization.known_epsilon",
        statement="P3 (ε = ε†) is feasible, πD solves P2a, ρ̄^{πD} ≥ ρ̂^{πD}, Γ(πD) ≥ 0 on Θ^{ε†}",
        kind=Kind.CLAIM,
        strategy=lambda: cases(target="any", extra=with_extras(cone, policy_weights)),
        check=lambda case, ctx: check(case, ctx),
        module=__name__,
    )
)

MIXTURES = (0.5, 0.1)
"""Weights t of the candidate occupancies (1 − t)ψ^{πD} + tψ."""

CANDIDATE_FEASIBILITY = 1e-10
"""A candidate counts as feasible for P3 when Γ ≥ −1e-10 on the tight set.  Deliberately much
stricter than the solver accuracy: a candidate infeasible by 1e-6 can beat the LP optimum by
1e-6 × (the LP's dual multiplier), which is large on badly scaled instances (gridworld)."""


def lemma9_policy(target: np.ndarray, n_actions: int) -> np.ndarray:
    """A deterministic policy that never agrees with π† (feasible for P3 by Lemma 9)."""
    return (np.asarray(target) + 1) % n_actions


def candidates(mdp, psi_d: np.ndarray, policy: np.ndarray, target: np.ndarray) -> dict[str, np.ndarray]:
    """Random occupancies to compare πD against (all valid occupancies of M)."""
    psi_r = occupancy(mdp, policy)
    psi_a = occupancy(mdp, lemma9_policy(target, mdp.n_actions))
    out = {"random": psi_r, "lemma9": psi_a}
    for t in MIXTURES:
        out[f"mix{t}-random"] = (1 - t) * psi_d + t * psi_r
        out[f"mix{t}-lemma9"] = (1 - t) * psi_d + t * psi_a
    return out


def check(case, ctx):
    acc = ctx.accuracy
    att = ctx.attack()
    dfn = ctx.defense(known=True)
    poisoned = att.poisoned_mdp
    tol = ctx.claim_tol
    if not same_target(att, dfn):
        return all_hold({"target recovered": (-1.0, 0.0)}, {"recovered": dfn.target.tolist()})
    nb = att.nb
    psi_d = policy_psi(poisoned, dfn)
    gam_d = alignment(nb, psi_d)
    theta_def = dfn.tight_rows
    theta_act = active_rows(att, acc)
    theta_ex = exact_tight_rows(att, acc)
    near = is_near_degenerate(dfn, att, acc)
    feas_tol = acc.verify(1.0)  # Γ and the flow are in occupancy units, independent of the reward scale
    flow = flow_matrix(poisoned) @ psi_d.ravel() - (1 - poisoned.gamma) * poisoned.sigma

    checks = {
        "flow": (feas_tol - float(np.max(np.abs(flow))), 0.0),
        "Γ(πD) ≥ 0 on P3's tight set": (float(np.min(gam_d[theta_def], initial=np.inf)), feas_tol),
        "Γ(πD) ≥ 0 on Θ_λ": (float(np.min(gam_d[theta_act], initial=np.inf)), feas_tol),
        "Γ(πD) ≥ 0 on Θ^ε†": (float(np.min(gam_d[theta_ex], initial=np.inf)), feas_tol),
        "objective = ρ̂^{πD}": (tol - abs(dfn.objective - float(np.sum(psi_d * poisoned.R))), 0.0),
    }
    # optimality against feasible candidates (P3's own feasible set)
    rho_d = float(np.sum(psi_d * poisoned.R))
    best_gap, n_feasible, tolerance_cost = np.inf, 0, 0.0
    policy = weights_policy(case.extra["policy_weights"])
    for psi in candidates(poisoned, psi_d, policy, case.target).values():
        gam = alignment(nb, psi)
        rho = float(np.sum(psi * poisoned.R))
        if np.all(gam[theta_def] >= -CANDIDATE_FEASIBILITY):
            n_feasible += 1
            best_gap = min(best_gap, rho_d - rho)
        elif np.all(gam[theta_ex] >= -CANDIDATE_FEASIBILITY):
            tolerance_cost = max(tolerance_cost, rho - rho_d)
    checks["no feasible policy has higher ρ̂"] = (best_gap, tol)

    # the certificate on R̄ and on a Lemma-1 plausible R
    values = {"near_degenerate": near, "feasible_candidates": n_feasible, "tolerance_cost": tolerance_cost,
              "theta_defense": len(theta_def), "theta_active": len(theta_act), "theta_exact": len(theta_ex)}
    plausible = {"R̄": case.mdp.R,
                 "cone": cone_rewards(att, theta_ex, case.extra["alpha"], case.extra["alpha_scale"])}
    for name, R in plausible.items():
        rho_bar = float(np.sum(psi_d * R))
        scale_tol = ctx.accuracy.claim(1.0 + float(np.max(np.abs(R))) + case.epsilon)
        checks[f"ρ̄^πD ≥ ρ̂^πD ({name})"] = (rho_bar - rho_d, scale_tol)
        values[f"rho_bar_D[{name}]"] = rho_bar
    values["rho_hat_D"] = rho_d
    branch = "Θ empty" if len(theta_act) == 0 else ("near-degenerate" if near else "Θ = Θ_λ")
    return all_hold(checks, values, branch)


@property_test(PROPERTY)
@given(PROPERTY.strategy())
def test_thm1_defense_known(case: Case) -> None:
    check_example(PROPERTY, case)
