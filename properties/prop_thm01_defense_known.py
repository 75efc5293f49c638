"""Theorem 1 (thm.defense_optimization.known_epsilon): the known-parameter defense.

P3 with ε = ε† is feasible; πD from ψ_max (Eq. 6) solves P2a; ρ̄^{πD} ≥ ρ̂^{πD}; Γ(πD) ≥ 0 on Θ^{ε†}.

Fidelity: checks the claim in full, for the tight set computed with the case's tolerance (drawn
from 1e-6, 1e-4, 1e-3: ``cases(vary_tolerance=True)``).  Checked on every pipeline's own πD
(``ctx.defense(known=True)``):

* feasibility: ψ^{πD} satisfies the Bellman flow and Γ_{s,a}(πD) ≥ 0 on the defense's tight set;
* optimality, independently of the pipelines (``prop_p2_reference``): Θ^{ε†} rebuilt from its
  definition (direct neighbour solves, exact gaps, the case's tolerance) must be the defense's;
  P2a on it — by Lemma 8 the LP above — is solved by another algorithm from another formulation,
  and ρ̂^{πD} must reach its optimum and the upper bound a dual certificate proves (the bound is
  recomputed from the problem data, so it is valid whatever the solver did), and not exceed it;
* the cost of the tolerance, asserted: P2a on the paper's exact Θ^{ε†} has optimum ≥ ρ̂^{πD}, equal
  to it when the two tight sets coincide, and at least the gain of any random candidate that is
  feasible for the exact Θ but not for the tolerance's (``tolerance_cost``);
* optimality against random feasible occupancies (kept as a second, solver-free witness): a
  random stochastic policy, Lemma 9's policy that never agrees with π†, and mixtures with ψ^{πD};
* the certificate ρ̄^{πD} ≥ ρ̂^{πD} on the true R̄ and on a plausible R = R̂ + Σ_Θ α φ (Lemma 1);
* Γ(πD) ≥ 0 on Θ_λ (the attack's active set) and on Θ^{ε†}, in units of μ^{π†}(s)².

Tolerances: Γ relative to μ(s)² (``alignment_tolerance``), scores relative to the reward range
(``score_tolerance``), both in ``rdverify.core.tolerances``.
"""

from __future__ import annotations

import numpy as np
from hypothesis import given
from rdverify.properties.prop_p2_reference import optimality_checks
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
from rdverify.core.tolerances import alignment_tolerance, certificate_tolerance, score_tolerance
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
        strategy=lambda: cases(target="any", vary_tolerance=True, extra=with_extras(cone, policy_weights)),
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


def plausible_coefficients(case, att, theta_ex: np.ndarray) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """R̄ (= R̂ + Φᵀλ, the attack's duals) and the Lemma-1 cone reward, each with its coefficients."""
    alpha, scale = case.extra["alpha"], case.extra["alpha_scale"]
    coef = np.zeros(len(att.nb.pairs))
    for k in theta_ex:
        coef[k] = scale * float(alpha[int(k) % len(alpha)])
    return {"R̄": (case.mdp.R, np.maximum(att.duals, 0.0)),
            "cone": (cone_rewards(att, theta_ex, alpha, scale), coef)}


def check(case, ctx):
    acc = ctx.accuracy
    att = ctx.attack()
    dfn = ctx.defense(known=True)
    poisoned = att.poisoned_mdp
    if not same_target(att, dfn):
        return all_hold({"target recovered": (-1.0, 0.0)}, {"recovered": dfn.target.tolist()})
    nb = att.nb
    psi_d = policy_psi(poisoned, dfn)
    gam_d = alignment(nb, psi_d)
    theta_def = dfn.tight_rows
    theta_act = active_rows(att, acc)
    theta_ex = exact_tight_rows(att, acc)
    near = is_near_degenerate(dfn, att, acc)
    feas_tol = acc.verify(1.0)  # the flow is in occupancy units, independent of the reward scale
    flow = flow_matrix(poisoned) @ psi_d.ravel() - (1 - poisoned.gamma) * poisoned.sigma
    gam_tol = alignment_tolerance(acc, nb.mu_target[[s for s, _ in nb.pairs]])  # units of μ(s)²
    s_tol = score_tolerance(acc, poisoned.R)

    def gamma_ok(rows: np.ndarray) -> tuple[float, float]:
        return float(np.min(gam_d[rows] + gam_tol[rows], initial=np.inf)), 0.0

    checks = {
        "flow": (feas_tol - float(np.max(np.abs(flow))), 0.0),
        "Γ(πD) ≥ 0 on P3's tight set": gamma_ok(theta_def),
        "Γ(πD) ≥ 0 on Θ_λ": gamma_ok(theta_act),
        "Γ(πD) ≥ 0 on Θ^ε†": gamma_ok(theta_ex),
        "objective = ρ̂^{πD}": (s_tol - abs(dfn.objective - float(np.sum(psi_d * poisoned.R))), 0.0),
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
    checks["no feasible policy has higher ρ̂"] = (best_gap, s_tol)
    more, ref_values = optimality_checks(ctx, poisoned, dfn, psi_d, case.epsilon, tolerance_cost)
    checks.update(more)

    # the certificate on R̄ and on a Lemma-1 plausible R
    values = {"near_degenerate": near, "feasible_candidates": n_feasible, "tolerance_cost": tolerance_cost,
              "theta_defense": len(theta_def), "theta_active": len(theta_act), "theta_exact": len(theta_ex),
              **ref_values}
    mu_k = nb.mu_target[[s for s, _ in nb.pairs]]
    for name, (R, coef) in plausible_coefficients(case, att, theta_ex).items():
        rho_bar = float(np.sum(psi_d * R))
        residual = float(np.max(np.abs(R - poisoned.R - (np.asarray(nb.phi).T @ coef).reshape(R.shape))))
        # in the units of ρ_R − ρ̂ = Σ c_k Γ_k; never above the claim tolerance it replaced
        c_tol = min(certificate_tolerance(acc, poisoned.R, coef, mu_k, residual),
                    acc.claim(1.0 + float(np.max(np.abs(R))) + case.epsilon))
        checks[f"ρ̄^πD ≥ ρ̂^πD ({name})"] = (rho_bar - rho_d, c_tol)
        values[f"rho_bar_D[{name}]"] = rho_bar
    values["rho_hat_D"] = rho_d
    branch = "Θ empty" if len(theta_act) == 0 else ("near-degenerate" if near else "Θ = Θ_λ")
    return all_hold(checks, values, branch)


@property_test(PROPERTY)
@given(PROPERTY.strategy())
def test_thm1_defense_known(case: Case) -> None:
    check_example(PROPERTY, case)
