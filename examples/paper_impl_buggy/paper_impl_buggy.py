"""A copy of examples/paper_impl/paper_impl.py with ONE deliberate bug, for rdverify to find.

    rdverify verify --impl examples/paper_impl_buggy/paper_impl_buggy.py:IMPLEMENTATION

The bug is the kind a careful person makes: :func:`state_occupancy` solves μ = σ + γ P_πᵀ μ, the
*unnormalised* discounted visitation count, instead of μ = (1 − γ)σ + γ P_πᵀ μ.  The paper's
occupancy measures include the factor (1 − γ) (they sum to 1), so every ψ^π here is 1/(1 − γ)
times too large and so is Φ (10× at γ = 0.9, 100× at γ = 0.99):

* the attack solves Φ R ≤ −(1 − γ)ε·1 in the paper's units: its R̂ is only (1 − γ)ε-robust, so
  it is not feasible for P1'' (π† does not beat its neighbours by ε), and its duals are the
  multipliers of the scaled Φ (1 − γ times the right size);
* the defense's gaps ρ̂^{π†} − ρ̂^{π†{s;a}} and ε̂ are inflated by 1/(1 − γ): with εD = ∞ the
  tight set is nearly the right one (only the tolerance shrinks by (1 − γ)), but with a finite εD
  or a known ε† the ε of Θ^ε is in the paper's units while the gaps are not, so Θ^ε is (usually)
  empty and πD degenerates to π†, whose ρ̂ is higher than P3's optimum allows.

Everything else is the correct implementation, unchanged.

The notation and the equations are those of examples/paper_impl/paper_impl.py (its docstrings).
"""

from __future__ import annotations

import math

import cvxpy as cp
import numpy as np

CLARABEL_OPTIONS = {"tol_gap_abs": 1e-10, "tol_gap_rel": 1e-10, "tol_feas": 1e-10, "max_iter": 500}
"""Clarabel at high accuracy: the answers are checked to about 1e-6 relative."""

UNIQUE_OPTIMUM = 1e-7
"""π† must beat each neighbour by more than this (relative to 1 + max|R̂|) to be uniquely optimal."""

EMPTY_STATE = 1e-10
"""A state whose occupancy Σ_a ψ(s, a) is at most this is never reached: Eq. 6 leaves πD free there."""


# ------------------------------------------------------------------ occupancy measures


def state_occupancy(P: np.ndarray, sigma: np.ndarray, gamma: float, policy: np.ndarray) -> np.ndarray:
    """μ^π for a deterministic π (one action per state) by one linear solve.

    μ^π is the solution of μ = (1 − γ)σ + γ P_πᵀ μ (Eq. bellman.occstate), i.e.
    μ^π = (1 − γ)(I − γ P_πᵀ)⁻¹ σ with P_π[s, s'] = P(s, π(s), s').
    """
    S = P.shape[0]
    P_pi = P[np.arange(S), policy, :]
    # BUG (deliberate): the right-hand side should be (1 − γ)σ; without the factor μ sums to
    # 1/(1 − γ), every occupancy measure and Φ are 1/(1 − γ) too large, and ε is in the wrong units.
    return np.linalg.solve(np.eye(S) - gamma * P_pi.T, sigma)


def occupancy(P: np.ndarray, sigma: np.ndarray, gamma: float, policy: np.ndarray) -> np.ndarray:
    """ψ^π(s, a) = 1{π(s) = a} μ^π(s) for a deterministic π (Eq. occupancy_measures_relation_b)."""
    S, A = P.shape[0], P.shape[1]
    psi = np.zeros((S, A))
    psi[np.arange(S), policy] = state_occupancy(P, sigma, gamma, policy)
    return psi


def neighbour_pairs(target: np.ndarray, n_actions: int) -> list[tuple[int, int]]:
    """The neighbours π†{s;a} of π†: every (s, a) with a ≠ π†(s), ordered by s then a."""
    return [(s, a) for s in range(len(target)) for a in range(n_actions) if a != target[s]]


def neighbour(target: np.ndarray, s: int, a: int) -> np.ndarray:
    """π†{s;a}: π† except that it takes action a at state s."""
    pi = np.array(target, dtype=np.int64)
    pi[s] = a
    return pi


def neighbour_matrix(P: np.ndarray, sigma: np.ndarray, gamma: float,
                     target: np.ndarray) -> tuple[np.ndarray, list[tuple[int, int]]]:
    """Φ, (S·(A − 1)) × (S·A): row (s, a) is ψ^{π†{s;a}} − ψ^{π†} (one linear solve per neighbour).

    By Lemma 2 (lm.rakhsha) these rows are all P1 needs: π† beats every deterministic policy by
    ε iff it beats every neighbour by ε, i.e. iff Φ R ≤ −ε·1 (ρ^{π†{s;a}} − ρ^{π†} = Φ(s, a)ᵀR).
    """
    pairs = neighbour_pairs(target, P.shape[1])
    psi_target = occupancy(P, sigma, gamma, target).ravel()
    phi = np.empty((len(pairs), P.shape[0] * P.shape[1]))
    for k, (s, a) in enumerate(pairs):
        phi[k] = occupancy(P, sigma, gamma, neighbour(target, s, a)).ravel() - psi_target
    return phi, pairs


# ------------------------------------------------------------------ an exactly optimal policy


def optimal_policy(P: np.ndarray, R: np.ndarray, gamma: float, max_iter: int = 10_000) -> np.ndarray:
    """An optimal deterministic policy of (P, R, γ) by policy iteration with exact evaluation.

    Evaluation: V = (I − γ P_π)⁻¹ r_π (a direct solve); improvement: switch to argmax_a Q(s, a)
    where that beats Q(s, π(s)) by more than a relative 1e-12 (so ties cannot make it cycle).
    Policy iteration stops after finitely many steps at an exact optimum, for every σ.
    """
    S = P.shape[0]
    rows = np.arange(S)
    threshold = 1e-12 * (1.0 + np.max(np.abs(R)) / (1.0 - gamma))
    pi = np.argmax(R, axis=1)
    for _ in range(max_iter):
        V = np.linalg.solve(np.eye(S) - gamma * P[rows, pi, :], R[rows, pi])
        Q = R + gamma * P @ V
        best = np.argmax(Q, axis=1)
        improve = Q[rows, best] > Q[rows, pi] + threshold
        if not improve.any():
            return pi.astype(np.int64)
        pi = np.where(improve, best, pi)
    raise RuntimeError("policy iteration did not converge")


# ------------------------------------------------------------------ the two problems


def _solve(problem: cp.Problem, what: str) -> None:
    problem.solve(solver=cp.CLARABEL, **CLARABEL_OPTIONS)
    if problem.status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE):
        raise RuntimeError(f"{what}: Clarabel returned status {problem.status}")


class PaperImplementation:
    """The attack (P1'') and the defense (P3 with Eq. 6), with the bug of :func:`state_occupancy`."""

    name = "paper-impl-buggy"

    def attack(self, P, R, sigma, gamma, target, epsilon):
        """R̂ = A(R̄, π†, ε): the solution of P1'' and its duals λ (Lemma 7).

            min_R ½‖R − R̄‖²   s.t.   Φ R ≤ −ε·1        (P1'', equivalent to P1 and P1')

        The objective is strongly convex, so R̂ is unique (Remark rem.unique.attack).  λ ≥ 0 are
        the multipliers of the rows of Φ, in Φ's order (s then a ≠ π†(s)): R̂ = R̄ − Φᵀλ.
        Returns ``(R̂, λ)``, R̂ of shape (S, A).
        """
        P, R, sigma = (np.asarray(x, dtype=float) for x in (P, R, sigma))
        target = np.asarray(target, dtype=np.int64)
        S, A = R.shape
        phi, _ = neighbour_matrix(P, sigma, float(gamma), target)
        r = cp.Variable(S * A)
        robust = phi @ r <= -float(epsilon) * np.ones(phi.shape[0])
        _solve(cp.Problem(cp.Minimize(0.5 * cp.sum_squares(r - R.ravel())), [robust]), "attack (P1'')")
        duals = np.maximum(np.asarray(robust.dual_value, dtype=float).ravel(), 0.0)
        return np.asarray(r.value, dtype=float).reshape(S, A), duals

    def defend(self, P, R_hat, sigma, gamma, *, epsilon_defense=None, epsilon_known=None, tolerance=1e-4):
        """πD from the poisoned rewards R̂ alone (Sections 4 and 5).  Returns ``(πD, ψ_max)``.

        1. π† is the unique optimal deterministic policy of R̂ (Section 2, problem statement);
        2. ε̂ = min over neighbours of ρ̂^{π†} − ρ̂^{π†{s;a}};
        3. ε = ε† when it is known (``epsilon_known``: problem P2a, Theorem 1), otherwise
           ε = min{εD, ε̂} (problem P2b, Theorem 5; ``epsilon_defense=None`` means εD = ∞);
        4. the tight set Θ^ε = {(s, a): ρ̂^{π†} − ρ̂^{π†{s;a}} = ε}, up to ``tolerance``
           (the footnote of Section 4; 1e-4 in the experiments of Section 6);
        5. P3:  max ⟨ψ, R̂⟩ over ψ ∈ Ψ (the Bellman flow constraints, Eqs. bellman.occupancy.1–2)
           s.t. Γ_{s,a}(ψ) = ⟨ψ^{π†{s;a}} − ψ^{π†}, ψ⟩ ≥ 0 for (s, a) ∈ Θ^ε;
        6. πD(a|s) = ψ_max(s, a) / Σ_a' ψ_max(s, a')  (Eq. 6; by Lemma 4, lm.syed, ψ_max = ψ^{πD}).
           At states ψ_max never reaches Eq. 6 is undefined (any choice gives the same ψ): πD
           follows π† there.
        """
        P, R_hat, sigma = (np.asarray(x, dtype=float) for x in (P, R_hat, sigma))
        gamma = float(gamma)
        S, A = R_hat.shape

        target = optimal_policy(P, R_hat, gamma)  # step 1
        phi, pairs = neighbour_matrix(P, sigma, gamma, target)
        gaps = -(phi @ R_hat.ravel())  # ρ̂^{π†} − ρ̂^{π†{s;a}}, one per neighbour
        epsilon_hat = float(np.min(gaps))  # step 2
        if not epsilon_hat > UNIQUE_OPTIMUM * (1.0 + np.max(np.abs(R_hat))):
            s, a = pairs[int(np.argmin(gaps))]
            raise ValueError(f"R̂ has no uniquely optimal policy: neighbour (s={s}, a={a}) "
                             f"is within {epsilon_hat:.3g} of the best")

        if epsilon_known is not None:  # step 3
            epsilon = float(epsilon_known)
        else:
            eps_d = math.inf if epsilon_defense is None else float(epsilon_defense)
            epsilon = min(eps_d, epsilon_hat)
        tight = np.flatnonzero(np.abs(gaps - epsilon) <= float(tolerance))  # step 4

        # step 5: ψ as a vector indexed by (s, a) in row-major order, like the rows of Φ.
        # Bellman flow (Eq. bellman.occupancy.1): Σ_a ψ(s, a) − γ Σ_{s',a'} P(s', a', s) ψ(s', a')
        # = (1 − γ)σ(s), and ψ ≥ 0 (Eq. bellman.occupancy.2).
        flow = np.kron(np.eye(S), np.ones((1, A))) - gamma * P.reshape(S * A, S).T
        psi = cp.Variable(S * A, nonneg=True)
        constraints = [flow @ psi == (1.0 - gamma) * sigma]
        if tight.size:
            constraints.append(phi[tight] @ psi >= 0)  # Γ_{s,a}(ψ) ≥ 0 on Θ^ε
        _solve(cp.Problem(cp.Maximize(R_hat.ravel() @ psi), constraints), "defense (P3)")

        psi_max = np.maximum(np.asarray(psi.value, dtype=float), 0.0).reshape(S, A)  # step 6
        mass = psi_max.sum(axis=1)
        policy = np.zeros((S, A))
        reached = mass > EMPTY_STATE
        policy[reached] = psi_max[reached] / mass[reached, None]
        policy[~reached, target[~reached]] = 1.0
        return policy, psi_max


IMPLEMENTATION = PaperImplementation()
