"""P2a / P2b solved independently of the defense's pipelines (issue 15, item 1); no property here.

Theorem 1 (P2a, ε = ε†) and Theorem 5 (P2b, ε = min{εD, ε̂}) say that πD solves the paper's
max-min problem.  By Lemma 8 / Lemma 12 the worst case of a policy over the plausible rewards is
ρ̂^π when Γ_{s,a}(π) ≥ 0 on Θ^ε and −∞ otherwise, so P2a / P2b is the LP

    max ⟨ψ, R̂⟩  s.t.  Σ_a ψ(s',a) − γ Σ_{s,a} P(s,a,s') ψ(s,a) = (1−γ)σ(s'),  ψ ≥ 0,
                      ⟨ψ^{π†{s;a}} − ψ^{π†}, ψ⟩ ≥ 0  for (s,a) ∈ Θ^ε.

Every pipeline builds Θ^ε with the same ``tight_set_for`` and the same Φ, so a wrong Θ cannot show
up as a differential between them.  Here everything is rebuilt from the definitions instead:

* the neighbour occupancies ψ^{π†{s;a}} by one direct linear solve per neighbour (not Φ's LU +
  Sherman–Morrison), the gaps ρ̂^{π†} − ρ̂^{π†{s;a}} and ε̂ from them;
* Θ^ε = {(s,a): |gap − ε| ≤ tolerance} with the stated tolerance (:func:`definition_tight_rows`),
  and the pairs on the boundary of that test (within roundoff of ``tolerance``), where the
  definition does not decide;
* the LP above, solved by HiGHS's interior-point method with crossover (the pipelines use the
  simplex) from a formulation built here (:func:`solve_p2`);
* a dual certificate (y, u ≤ 0) and the bound it proves, ⟨ψ, R̂⟩ ≤ (1−γ)σᵀ(−y) − min_j r_j for
  *every* feasible ψ (weak duality with Σψ = 1; :func:`dual_bound`).  The bound is recomputed from
  the problem data, so it holds whatever the solver did; a check compares ρ̂^{πD} with it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import linprog

from rdverify.core.errors import SolverError
from rdverify.core.mdp import MDP
from rdverify.core.occupancy import occupancy
from rdverify.core.policy import neighbour
from rdverify.core.tolerances import Accuracy


@dataclass(frozen=True)
class Definition:
    """π†'s neighbours and gaps under R̂, from direct solves (one per neighbour)."""

    pairs: tuple[tuple[int, int], ...]  # (s, a), a ≠ π†(s), by s then a (Φ's row order)
    psi_target: np.ndarray  # ψ^{π†}, (S, A)
    phi: np.ndarray  # rows ψ^{π†{s;a}} − ψ^{π†}, (K, S·A)
    gaps: np.ndarray  # ρ̂^{π†} − ρ̂^{π†{s;a}}, (K,)
    mu: np.ndarray  # μ^{π†}(s) of each neighbour's state, (K,)

    @property
    def epsilon_hat(self) -> float:
        """ε̂ = min over neighbours of ρ̂^{π†} − ρ̂^{π†{s;a}} (Section 5)."""
        return float(np.min(self.gaps))


def definition(poisoned: MDP, target: np.ndarray) -> Definition:
    """ψ^{π†}, every ψ^{π†{s;a}} and every gap under R̂, each from its own linear solve."""
    S, A = poisoned.n_states, poisoned.n_actions
    target = np.asarray(target, dtype=np.int64)
    psi_t = occupancy(poisoned, target)
    pairs = tuple((s, a) for s in range(S) for a in range(A) if a != target[s])
    rows = [(occupancy(poisoned, neighbour(target, s, a)) - psi_t).ravel() for s, a in pairs]
    phi = np.array(rows).reshape(len(pairs), S * A)
    gaps = -(phi @ poisoned.R.ravel())
    mu = np.array([psi_t[s, target[s]] for s, _ in pairs])
    return Definition(pairs, psi_t, phi, gaps, mu)


def definition_tight_rows(d: Definition, epsilon: float, tolerance: float) -> np.ndarray:
    """Θ^ε = {(s,a): |ρ̂^{π†} − ρ̂^{π†{s;a}} − ε| ≤ tolerance}, as rows of ``d.pairs``."""
    return np.flatnonzero(np.abs(d.gaps - epsilon) <= tolerance).astype(np.int64)


def boundary_rows(d: Definition, epsilon: float, tolerance: float, roundoff: float) -> np.ndarray:
    """Pairs whose |gap − ε| is within ``roundoff`` of ``tolerance``: there two correct
    computations of the gap may decide membership of Θ^ε differently."""
    return np.flatnonzero(np.abs(np.abs(d.gaps - epsilon) - tolerance) <= roundoff).astype(np.int64)


@dataclass(frozen=True)
class P2Solution:
    """The optimum of P2a/P2b on a given Θ and the dual certificate of it."""

    value: float  # max ⟨ψ, R̂⟩ over the feasible set
    psi: np.ndarray  # an optimal ψ, (S, A)
    y: np.ndarray  # duals of the flow equations (scipy's sign: ∂ min / ∂ b_eq)
    u: np.ndarray  # duals of −Γ ≤ 0 (≤ 0)
    bound: float  # the upper bound the certificate proves (:func:`dual_bound`)


def _problem(poisoned: MDP, d: Definition, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray,
                                                                        np.ndarray]:
    """(c, A_eq, b_eq, H) of min cᵀψ s.t. A_eq ψ = b_eq, Hψ ≤ 0, ψ ≥ 0, built from the definitions."""
    S, A = poisoned.n_states, poisoned.n_actions
    A_eq = np.zeros((S, S * A))
    for s in range(S):
        for a in range(A):
            A_eq[s, s * A + a] += 1.0
            A_eq[:, s * A + a] -= poisoned.gamma * poisoned.P[s, a, :]
    b_eq = (1.0 - poisoned.gamma) * poisoned.sigma
    H = -d.phi[np.asarray(rows, dtype=np.int64)]
    return -poisoned.R.ravel(), A_eq, b_eq, H


def dual_bound(poisoned: MDP, d: Definition, rows: np.ndarray, y: np.ndarray, u: np.ndarray) -> float:
    """The upper bound on ⟨ψ, R̂⟩ over P3's feasible set on Θ = ``rows`` that (y, u) proves.

    For min cᵀψ, A_eq ψ = b, Hψ ≤ 0, ψ ≥ 0 and any y, u ≤ 0 (u is clipped to ≤ 0 first), with
    r = c − A_eqᵀy − Hᵀu: cᵀψ = bᵀy + uᵀHψ + rᵀψ ≥ bᵀy + min_j r_j, since uᵀHψ ≥ 0 and ψ is a
    probability vector (the flow equations sum to Σψ = 1).  Valid for every (y, u): a wrong
    certificate gives a weak bound, never a false one."""
    c, A_eq, b_eq, H = _problem(poisoned, d, rows)
    u = np.minimum(np.asarray(u, dtype=float), 0.0)
    r = c - A_eq.T @ y - (H.T @ u if len(u) else 0.0)
    return -(float(b_eq @ y) + float(np.min(r)))


def solve_p2(poisoned: MDP, d: Definition, rows: np.ndarray, accuracy: Accuracy) -> P2Solution:
    """max ⟨ψ, R̂⟩ on Θ = ``rows`` (P2a / P2b by Lemma 8 / 12), by HiGHS's interior point + crossover.

    Raises SolverError (the example is inconclusive) unless HiGHS reports an optimum."""
    c, A_eq, b_eq, H = _problem(poisoned, d, rows)
    res = linprog(c, A_ub=H if len(H) else None, b_ub=np.zeros(len(H)) if len(H) else None,
                  A_eq=A_eq, b_eq=b_eq, bounds=(0, None), method="highs-ipm",
                  options={"primal_feasibility_tolerance": max(accuracy.eps, 1e-10),
                           "dual_feasibility_tolerance": max(accuracy.eps, 1e-10)})
    if res.status != 0:
        raise SolverError("reference-highs-ipm", str(res.status), str(res.message))
    y = np.asarray(res.eqlin.marginals, dtype=float)
    u = np.asarray(res.ineqlin.marginals, dtype=float) if len(H) else np.zeros(0)
    psi = np.asarray(res.x, dtype=float).reshape(poisoned.R.shape)
    return P2Solution(float(-res.fun), psi, y, u, dual_bound(poisoned, d, rows, y, u))


Check = tuple[float, float]

EXACT_TIE = 10.0
"""The paper's exact Θ^ε: |gap − ε| ≤ 10·eps·(scale + ε), roundoff of a polished attack's active
constraints (a tolerance-free tight set; the verification tolerance 1e3·eps can exceed the gap
between ε† and an εD just below it)."""


def optimality_checks(ctx, poisoned: MDP, dfn, psi_d: np.ndarray, epsilon: float | None,
                      candidate_cost: float = 0.0) -> tuple[dict[str, Check], dict]:
    """πD solves P2a (``epsilon`` = ε†) or P2b (``epsilon`` None: min{εD, ε̂}), checked against
    :func:`solve_p2` on Θ^ε from its definition with the case's tolerance, and by the certificate.

    Checks: the defense's Θ is the definition's (pairs on the boundary of the tolerance test
    excepted); Γ(πD) ≥ 0 on it in units of μ(s)²; ρ̂^{πD} attains the reference optimum and the
    certified bound, and does not exceed it (else πD is infeasible).  The cost of the tolerance:
    the optimum on the paper's exact Θ^ε (gaps equal to ε up to roundoff) is ≥ ρ̂^{πD}, equal when
    the two tight sets are equal, and ≥ the cost a random candidate showed (``candidate_cost``).
    A reference solve whose certificate is not tight raises SolverError (inconclusive)."""
    from rdverify.core.tolerances import alignment_tolerance, score_tolerance

    acc, case = ctx.accuracy, ctx.case
    d = definition(poisoned, dfn.target)
    eps = min(case.epsilon_defense, d.epsilon_hat) if epsilon is None else epsilon
    s_tol = score_tolerance(acc, poisoned.R)
    roundoff = acc.eps * poisoned.scale
    rows = definition_tight_rows(d, eps, dfn.tolerance)
    edge = set(map(int, boundary_rows(d, eps, dfn.tolerance, roundoff)))
    mismatch = (set(map(int, rows)) ^ set(map(int, dfn.tight_rows))) - edge
    ref = solve_p2(poisoned, d, rows, acc)
    if ref.bound - ref.value > s_tol:
        raise SolverError("reference-highs-ipm", "certificate not tight",
                          f"bound {ref.bound!r} vs value {ref.value!r}")
    rho_d = float(np.sum(psi_d * poisoned.R))
    gam = d.phi[rows] @ psi_d.ravel()
    gam_tol = alignment_tolerance(acc, d.mu[rows])
    exact = definition_tight_rows(d, eps, min(dfn.tolerance, EXACT_TIE * acc.eps * (poisoned.scale + eps)))
    same = set(map(int, exact)) == set(map(int, rows))
    ref_exact = ref if same else solve_p2(poisoned, d, exact, acc)
    cost = ref_exact.value - rho_d
    checks: dict[str, Check] = {
        "ε of the defense = ε from the definition": (s_tol - abs(dfn.epsilon - eps), 0.0),
        "Θ of the defense = Θ from the definition": (-float(len(mismatch)), 0.0),
        "Γ(πD) ≥ 0 on Θ from the definition (units of μ(s)²)":
            (float(np.min(gam + gam_tol, initial=np.inf)), 0.0),
        "ρ̂^{πD} ≥ optimum of the reference solve": (rho_d - ref.value, s_tol),
        "ρ̂^{πD} ≥ certified bound (dual certificate)": (rho_d - ref.bound, s_tol),
        "ρ̂^{πD} ≤ certified bound (πD feasible)": (ref.bound - rho_d, s_tol),
        "cost of the tolerance ≥ 0": (cost, s_tol),
        "cost of the tolerance ≥ a candidate's": (cost - candidate_cost, s_tol),
    }
    if same:
        checks["no cost when Θ = Θ exact"] = (-abs(cost), s_tol)
    values = {"reference_value": ref.value, "certified_bound": ref.bound, "rho_hat_D": rho_d,
              "theta_definition": [list(d.pairs[k]) for k in rows], "theta_boundary": len(edge),
              "theta_exact": len(exact), "tolerance_cost_exact": cost, "exact_value": ref_exact.value,
              "score_tolerance": s_tol, "epsilon_definition": eps}
    return checks, values
