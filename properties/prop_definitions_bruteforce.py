"""The theorems' quantities against brute force from their definitions (issue 14, Section 2–4).

On generated small MDPs (S ≤ 4, A ≤ 3: ``rdverify.strategies.definitions``, with several tight
pairs, ties in R̄ and reducible dynamics), every quantity the theorems use is recomputed here from
its definition in the paper, by enumerating the A^S deterministic policies, and compared with what
rdverify computes (``rdverify.core`` and the pipelines' defenses):

* μ^π(s) = E[(1−γ) Σ_t γ^{t−1} 1{s_t = s}] as the truncated series (1−γ) σᵀ Σ_{t<4096} (γP_π)^t
  (summed by doubling, no linear solve), ψ^π(s, a) = μ^π(s) π(a|s), ρ^π = ⟨ψ^π, R⟩ — for every
  deterministic π and for πD;
* max_π ρ̄^π and the recovered π† = argmax_π ρ̂^π (unique), over all deterministic policies;
* Φ's rows ψ^{π†{s;a}} − ψ^{π†} in the order (s, then a ≠ π†(s));
* ε̂ = min_{s,a} ρ̂^{π†} − ρ̂^{π†{s;a}} and the tight sets Θ^ε = {(s,a): |gap − ε| ≤ tolerance} for
  ε = ε† (known parameter) and ε = min{εD, ε̂} (unknown), as each pipeline's defense computed them;
* Γ_{s,a}(π) = ⟨Φ_{s,a}, ψ^π⟩ for every deterministic π and for πD;
* ζ = max_{(s,a)∈Θ, π det.} (Γ(π) − Γ(πD)) / (Γ(πD) − Γ(π†)) on the known-parameter Θ^{ε†}
  (0 if Θ = ∅, ∞ if a denominator is 0, Remark zeta_infinity) and ζ/(1+ζ);
* β^μ = max_{s,a} ‖μ^{π†{s;a}} − μ^{π†}‖∞ and μ_min = min_{π,s} μ^π(s) (0 on reducible MDPs);
* Δ^π = max_π' ρ̄^{π'} − ρ̄^π for π = πD and π†, and Δ̂ = ρ̂^{π†} − ρ̂^{πD}, as the theorem
  properties compute them (``prop_thm_common.scores``).

The branch counts the tight pairs (|Θ^{ε†}| = 0, 1, ≥ 2), whether μ_min = 0 and whether R̄ has
several optimal deterministic policies, so the run's statistics show how many examples had ≥ 2
tight pairs.

Fidelity: not a claim of the paper but its definitions, each in full, recomputed independently;
limited to S ≤ 4, A ≤ 3, where enumerating the A^S deterministic policies is cheap.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
from hypothesis import given
from rdverify.properties.prop_thm_common import all_hold, scores
from rdverify.strategies.definitions import definition_cases

from rdverify.core.influence import beta_mu, influence, mu_min, zeta, zeta_factor
from rdverify.core.mdp import MDP
from rdverify.core.neighbour import alignment, neighbours
from rdverify.core.occupancy import occupancy, optimal_policy, optimal_score, score, state_occupancy
from rdverify.core.tolerances import LINEAR_ALGEBRA_TOLERANCE
from rdverify.suite.case import Case
from rdverify.suite.property import Kind, Property, register
from rdverify.suite.runner import check_example, property_test

SERIES_DOUBLINGS = 12
"""μ^π's series is summed over t < 2^12 = 4096 steps: γ^4096 < 1e-17 for every generated γ ≤ 0.99."""

BOUNDARY = 1e-7
"""A gap within this of the tight-set tolerance's edge is left out of the Θ comparison (either
answer is right at solver accuracy)."""

TIE = 1e-7
"""|Γ(πD) − Γ(π†)| below this on a tight pair is a tie: ζ's finite/∞ branch is then not compared."""


# ------------------------------------------------------------------ the definitions, enumerated


def deterministic_policies(S: int, A: int) -> list[tuple[int, ...]]:
    """Π^det: every action vector (A^S of them)."""
    return list(itertools.product(range(A), repeat=S))


def one_hot(pi: tuple[int, ...] | np.ndarray, A: int) -> np.ndarray:
    """The (S, A) stochastic form of an action vector."""
    out = np.zeros((len(pi), A))
    for s, a in enumerate(pi):
        out[s, int(a)] = 1.0
    return out


def chain_matrix(mdp: MDP, pi: np.ndarray) -> np.ndarray:
    """P_π(s, s') = Σ_a π(a|s) P(s, a, s'), entry by entry."""
    S, A = mdp.n_states, mdp.n_actions
    out = np.zeros((S, S))
    for s in range(S):
        for a in range(A):
            out[s] += pi[s, a] * mdp.P[s, a]
    return out


def mu_series(mdp: MDP, pi: np.ndarray) -> np.ndarray:
    """μ^π = (1−γ) σᵀ Σ_{t ≥ 0} (γP_π)^t, the defining series, summed by doubling."""
    step = mdp.gamma * chain_matrix(mdp, pi)
    total, power = np.eye(mdp.n_states), step  # Σ_{t<1} and (γP)^1
    for _ in range(SERIES_DOUBLINGS):
        total = total + total @ power  # Σ_{t<2n} = Σ_{t<n} + Σ_{t<n}·(γP)^n
        power = power @ power
    return (1.0 - mdp.gamma) * (mdp.sigma @ total)


def psi_series(mdp: MDP, pi: np.ndarray) -> np.ndarray:
    """ψ^π(s, a) = μ^π(s) π(a|s)."""
    return mu_series(mdp, pi)[:, None] * pi


def neighbour_pairs_by_definition(target: np.ndarray, A: int) -> list[tuple[int, int]]:
    """(s, a) with a ≠ π†(s), by s then a (Φ's rows)."""
    return [(s, a) for s in range(len(target)) for a in range(A) if a != int(target[s])]


def phi_by_definition(mdp: MDP, target: np.ndarray) -> tuple[list[tuple[int, int]], np.ndarray]:
    """Φ: rows ψ^{π†{s;a}} − ψ^{π†}, flattened (K, S·A)."""
    A = mdp.n_actions
    pairs = neighbour_pairs_by_definition(target, A)
    base = psi_series(mdp, one_hot(target, A))
    rows = []
    for s, a in pairs:
        nb = np.array(target, dtype=np.int64)
        nb[s] = a
        rows.append((psi_series(mdp, one_hot(nb, A)) - base).ravel())
    return pairs, np.array(rows).reshape(len(pairs), mdp.n_states * A)


def zeta_by_definition(gammas_det: np.ndarray, gamma_d: np.ndarray, gamma_t: np.ndarray) -> float:
    """ζ over the given tight rows: ``gammas_det`` (policies, rows) Γ of every deterministic π."""
    if gamma_d.size == 0:
        return 0.0
    den = gamma_d - gamma_t
    if np.any(den <= 0):
        return math.inf
    return float(np.max((gammas_det - gamma_d[None, :]) / den[None, :]))


def factor_of(z: float) -> float:
    """ζ/(1+ζ), 1 for ζ = ∞ (Remark zeta_infinity)."""
    return 1.0 if math.isinf(z) else z / (1.0 + z)


def comparable_rows(gaps: np.ndarray, epsilon: float, tolerance: float) -> np.ndarray:
    """The rows whose gap is not within BOUNDARY of the tight-set tolerance's edge."""
    return np.flatnonzero(np.abs(np.abs(gaps - epsilon) - tolerance) > BOUNDARY)


def theta_by_definition(gaps: np.ndarray, epsilon: float, tolerance: float) -> set[int]:
    return {int(k) for k in np.flatnonzero(np.abs(gaps - epsilon) <= tolerance)}


def _set_error(computed, expected: set[int], comparable: np.ndarray) -> float:
    keep = set(map(int, comparable))
    return float(len((set(map(int, computed)) ^ expected) & keep))


# ----------------------------------------------------------------------------- the check


def check(case, ctx):
    mdp, target = case.mdp, np.asarray(case.target, dtype=np.int64)
    S, A, gamma = mdp.n_states, mdp.n_actions, mdp.gamma
    att = ctx.attack()
    known, unknown = ctx.defense(known=True), ctx.defense()
    R_bar, R_hat = mdp.R, np.asarray(att.poisoned)
    poisoned = att.poisoned_mdp
    occ_tol = LINEAR_ALGEBRA_TOLERANCE / (1.0 - gamma)
    val_tol = occ_tol * (1.0 + float(np.max(np.abs(R_hat))) + float(np.max(np.abs(R_bar))))
    errors: dict[str, tuple[float, float]] = {}  # name -> (error, tolerance)

    def err(name: str, value: float, tol: float) -> None:
        old = errors.get(name, (0.0, tol))[0]
        errors[name] = (max(old, float(value)), tol)

    pis = deterministic_policies(S, A)
    mus = np.array([mu_series(mdp, one_hot(p, A)) for p in pis])  # (N, S)
    psis = np.array([mus[i][:, None] * one_hot(p, A) for i, p in enumerate(pis)])  # (N, S, A)
    rho_bar = np.einsum("nsa,sa->n", psis, R_bar)
    rho_hat = np.einsum("nsa,sa->n", psis, R_hat)
    for i, p in enumerate(pis):
        vec = np.array(p, dtype=np.int64)
        err("μ^π", np.max(np.abs(state_occupancy(mdp, vec) - mus[i])), occ_tol)
        err("ψ^π", np.max(np.abs(occupancy(mdp, vec) - psis[i])), occ_tol)
        err("ρ^π", abs(score(mdp, vec) - rho_bar[i]), val_tol)
        err("ρ^π", abs(score(poisoned, vec) - rho_hat[i]), val_tol)

    # max over deterministic policies: the optimum of R̄ and the recovered (unique) π† of R̂
    best = float(np.max(rho_bar))
    n_optimal = int(np.sum(rho_bar >= best - val_tol))
    err("max_π ρ̄^π", abs(optimal_score(mdp) - best), val_tol)
    err("max_π ρ̄^π", best - rho_bar[pis.index(tuple(int(a) for a in optimal_policy(mdp)))], val_tol)
    i_hat = int(np.argmax(rho_hat))
    err("π† = argmax_π ρ̂^π", float(not np.array_equal(np.array(pis[i_hat]), known.target)), 0.0)

    # Φ, ε̂, Θ^ε
    pairs, phi = phi_by_definition(mdp, target)
    nb = neighbours(mdp, target)
    err("Φ row order", float(list(nb.pairs) != pairs), 0.0)
    err("Φ", np.max(np.abs(np.asarray(nb.phi) - phi), initial=0.0), occ_tol)
    base = psi_series(mdp, one_hot(target, A)).ravel()
    gaps = -(phi @ R_hat.ravel())  # ρ̂^{π†} − ρ̂^{π†{s;a}}
    eps_hat = float(np.min(gaps))
    err("ε̂", abs(known.epsilon_hat - eps_hat), val_tol)
    err("ε̂", abs(unknown.epsilon_hat - eps_hat), val_tol)
    theta = theta_by_definition(gaps, case.epsilon, case.tolerance)
    comparable = comparable_rows(gaps, case.epsilon, case.tolerance)
    err("Θ^{ε†}", _set_error(known.tight_rows, theta, comparable), 0.0)
    eps_unknown = min(case.epsilon_defense, eps_hat)
    err("ε = min{εD, ε̂}", abs(unknown.epsilon - eps_unknown), val_tol)
    theta_u = theta_by_definition(gaps, eps_unknown, case.tolerance)
    err("Θ^{min{εD, ε̂}}",
        _set_error(unknown.tight_rows, theta_u, comparable_rows(gaps, eps_unknown, case.tolerance)), 0.0)

    # Γ for every deterministic policy and for πD
    gammas_det = psis.reshape(len(pis), S * A) @ phi.T  # (N, K)
    for i in range(len(pis)):
        err("Γ(π)", np.max(np.abs(alignment(nb, psis[i]) - gammas_det[i]), initial=0.0), occ_tol)
    psi_d = psi_series(poisoned, np.asarray(known.policy))
    err("ψ^{πD}", np.max(np.abs(occupancy(poisoned, known.policy) - psi_d)), occ_tol)
    gamma_d_all = phi @ psi_d.ravel()
    err("Γ(πD)", np.max(np.abs(alignment(nb, psi_d) - gamma_d_all), initial=0.0), occ_tol)

    # ζ and ζ/(1+ζ) on Θ^{ε†} (the known-parameter defense's rows)
    rows = np.asarray(sorted(theta & set(map(int, known.tight_rows))), dtype=np.int64)
    if set(map(int, known.tight_rows)) == set(map(int, rows)):
        gamma_t = phi[rows] @ base
        z_bf = zeta_by_definition(gammas_det[:, rows], gamma_d_all[rows], gamma_t)
        z, f = zeta(poisoned, nb, rows, psi_d), zeta_factor(poisoned, nb, rows, psi_d)
        den = gamma_d_all[rows] - gamma_t
        if rows.size == 0 or float(np.min(np.abs(den))) > TIE:
            same_branch = math.isinf(z) == math.isinf(z_bf)
            err("ζ (0 / finite / ∞)", float(not same_branch), 0.0)
            if same_branch and not math.isinf(z):
                rel_tol = occ_tol / max(TIE, float(np.min(den, initial=1.0)))
                err("ζ", abs(z - z_bf) / (1.0 + abs(z_bf)), rel_tol)
        err("ζ/(1+ζ)", abs(f - factor_of(z)), 1e-12)
        if not (rows.size and float(np.min(np.abs(den))) <= TIE):
            err("ζ/(1+ζ) by definition", abs(f - factor_of(z_bf)), occ_tol / TIE)

    # β^μ, μ_min
    mu_t = mu_series(mdp, one_hot(target, A))
    beta_bf = max((float(np.max(np.abs(mu_series(mdp, one_hot(_nb(target, s, a), A)) - mu_t)))
                   for s, a in pairs), default=0.0)
    err("β^μ", abs(beta_mu(nb) - beta_bf), occ_tol)
    mu_min_bf = float(np.min(mus))
    err("μ_min", abs(mu_min(mdp) - mu_min_bf), occ_tol)

    # Δ^{πD}, Δ^{π†}, Δ̂ (as the theorem properties compute them)
    rho_bar_d = float(np.sum(psi_series(mdp, np.asarray(known.policy)) * R_bar))
    rho_hat_d = float(np.sum(psi_d * R_hat))
    rho_bar_t, rho_hat_t = float(np.sum(base * R_bar.ravel())), float(np.sum(base * R_hat.ravel()))
    err("Δ^{πD}", abs(influence(mdp, known.policy) - (best - rho_bar_d)), val_tol)
    err("Δ^{π†}", abs(influence(mdp, target) - (best - rho_bar_t)), val_tol)
    q = scores(mdp, poisoned, target, known.policy)
    err("Δ^{πD}", abs(q["Delta_D"] - (best - rho_bar_d)), val_tol)
    err("Δ^{π†}", abs(q["Delta_T"] - (best - rho_bar_t)), val_tol)
    err("Δ̂", abs(q["Delta_hat"] - (rho_hat_t - rho_hat_d)), val_tol)

    n_theta = len(known.tight_rows)
    values = {"tight_pairs": n_theta, "tight_pairs_unknown": len(unknown.tight_rows),
              "optimal_policies": n_optimal, "mu_min": mu_min_bf, "beta_mu": beta_bf,
              "epsilon_hat": eps_hat, "family": case.family}
    checks = {name: (tol - e, 0.0) for name, (e, tol) in errors.items()}
    branch = (f"|Θ^ε†| {'≥ 2' if n_theta >= 2 else f'= {n_theta}'}; "
              f"{'μ_min = 0' if mu_min_bf <= occ_tol else 'μ_min > 0'}; "
              f"{'tied optima' if n_optimal > 1 else 'unique optimum'}")
    return all_hold(checks, values, branch)


def _nb(target: np.ndarray, s: int, a: int) -> np.ndarray:
    out = np.array(target, dtype=np.int64)
    out[s] = a
    return out


PROPERTY = register(
    Property(
        id="definitions-bruteforce",
        claim="Theorem 2 (definitions)",
        label="thm.attack_influence_a",
        statement="Φ, μ^π, ψ^π, ε̂, Θ^ε, Γ, ζ, ζ/(1+ζ), β^μ, μ_min, Δ and max/min over deterministic "
                  "policies equal their definitions, enumerated on small MDPs",
        kind=Kind.CLAIM,
        strategy=lambda: definition_cases(),
        check=lambda case, ctx: check(case, ctx),
        module=__name__,
        max_examples=100,
    )
)


@property_test(PROPERTY)
@given(PROPERTY.strategy())
def test_definitions_bruteforce(case: Case) -> None:
    check_example(PROPERTY, case)
