"""The sparse attack (P1'') and defense (P3): the advantage-form problems of :mod:`rdverify.core.sparse`.

The attack's constraint Φ_k R ≤ −ε becomes, with the values V as extra variables tied to R by
the sparse Bellman equations, A(s, a) ≤ −ε / μ^{π†{s;a}}(s) (one sparse row per neighbour).
The defense's Γ constraints are the same identity with ψ as the "reward":
Γ_{s,a}(ψ) ≥ 0  ⇔  ψ(s,a) + γ P(s,a,·)·y − y(s) ≥ 0 with (I − γP_{π†}) y = ψ_{π†}, y ≥ 0
auxiliary variables.  The LP is first tried at the guessed optimal basis of
:mod:`rdverify.solvers.activeset` (sparse LU per vertex); if that vertex is not optimal,
HiGHS's simplex runs warm-started from it on small MDPs, and piqp's sparse interior-point
solver on larger ones (see :func:`_solve_defense_lp`).

Every answer is verified as the dense pipelines' are: the KKT residuals of the sparse problem,
the duality gap, and feasibility *in the original formulation* (the neighbour gaps recomputed by
exact sparse solves), with the tolerances of :mod:`rdverify.core.tolerances`.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from rdverify.core.errors import InvalidInput, SolverError
from rdverify.core.mdp import MDP, check_target
from rdverify.core.sparse import (
    SparseMDP,
    SparseNeighbours,
    _target_rows,
    as_sparse,
    sparse_neighbours,
    sparse_optimal_policy,
)
from rdverify.core.tolerances import DEFAULT, TIGHT_SET_TOLERANCE, Accuracy
from rdverify.pipelines.attack import Attack, check_epsilon
from rdverify.pipelines.defense import Defense, Recovered, unique_target

# ------------------------------------------------------------------------------ the attack


@dataclass(frozen=True)
class SparseAttack(Attack):
    """An :class:`Attack` whose MDP may be a :class:`SparseMDP`."""

    @property
    def poisoned_mdp(self):  # type: ignore[override]
        if isinstance(self.mdp, SparseMDP):
            return self.mdp.with_rewards(self.poisoned).with_target(self.target)
        return MDP(self.mdp.P, self.poisoned, self.mdp.sigma, self.mdp.gamma, self.target, self.mdp.name)


def _attack_matrices(nb: SparseNeighbours, epsilon: float):
    """x = [R (S·A); V (S)]:  min ½‖R − R̄‖²  s.t.  C x = 0 (Bellman),  G x ≤ h (advantage form)."""
    m = nb.mdp
    S, A, gamma = m.n_states, m.n_actions, m.gamma
    n = S * A
    t_rows = _target_rows(S, A, nb.target)
    sel_t = sp.csr_matrix((np.ones(S), (np.arange(S), t_rows)), shape=(S, n))
    P_t = m.P[t_rows]
    C = sp.hstack([-sel_t, sp.identity(S) - gamma * P_t], format="csc")
    s_idx, a_idx = nb.s_idx, nb.a_idx
    K = len(nb.pairs)
    rows = s_idx * A + a_idx
    sel_k = sp.csr_matrix((np.ones(K), (np.arange(K), rows)), shape=(K, n))
    e_s = sp.csr_matrix((np.ones(K), (np.arange(K), s_idx)), shape=(K, S))
    G = sp.hstack([sel_k, gamma * m.P[rows] - e_s], format="csc")
    h = -epsilon / nb.mu_at_state
    Pq = sp.diags(np.concatenate([np.ones(n), np.zeros(S)]), format="csc")
    q = np.concatenate([-m.R.ravel(), np.zeros(S)])
    return Pq, q, C, G, h


def _qp_residuals(Pq, q, C, G, h, x, nu, z) -> dict[str, float]:
    slack = G @ x - h
    stat = Pq @ x + q + C.T @ nu + G.T @ z
    zscale = 1.0 + float(np.max(np.abs(z), initial=0.0))
    primal_obj = 0.5 * float(x @ (Pq @ x)) + float(q @ x)
    dual_obj = -0.5 * float(x @ (Pq @ x)) - float(h @ z)
    return {
        "stationarity": float(np.max(np.abs(stat), initial=0.0)),
        "equality": float(np.max(np.abs(C @ x), initial=0.0)),
        "primal": float(np.max(slack, initial=0.0)),
        "dual": float(max(0.0, -float(np.min(z, initial=0.0)))),
        "complementarity": float(np.max(np.abs(z * slack), initial=0.0)) / zscale,
        "gap": abs(primal_obj - dual_obj) / (1.0 + abs(primal_obj)),
    }


POLISH_THRESHOLDS = (1e-9, 1e-7, 1e-5, 1e-4, 1e-3)
"""Slack thresholds (relative to scale) tried, in order, to guess the attack's active set."""


def _polish(Pq, q, C, G, h, x, accuracy: Accuracy, scale: float):
    """Refine a verified interior-point answer to the exact KKT point of its active set.

    The sparse twin of :func:`rdverify.solvers.certification.polish_qp`: on degenerate attacks
    (tight pairs with zero multiplier) an interior-point iterate is only accurate to about
    √(complementarity) even when every residual is below the solver accuracy.  Take the
    constraints with slack within a threshold as active, solve the equality-constrained
    QP's sparse KKT system by one sparse LU, and accept the point only if it satisfies the
    full KKT conditions to the solver accuracy itself (a KKT point of a convex QP is its
    optimum).  Returns (x, ν, z) or None (the solver's answer is kept).
    """
    from scipy.sparse.linalg import splu

    n, n_eq = x.shape[0], C.shape[0]
    slack = G @ x - h
    strict = accuracy.eps * scale
    tried: set[tuple[int, ...]] = set()
    for threshold in POLISH_THRESHOLDS:
        active = np.flatnonzero(slack >= -threshold * scale)
        key = tuple(int(k) for k in active)
        if key in tried:
            continue
        tried.add(key)
        GA = G[active]
        m = len(active)
        kkt = sp.bmat(
            [[Pq, C.T, GA.T], [C, None, None], [GA, None, None]], format="csc"
        )
        kkt = kkt + sp.diags(np.zeros(n + n_eq + m), format="csc")  # explicit diagonal for splu
        rhs = np.concatenate([-q, np.zeros(n_eq), h[active]])
        try:
            sol = splu(kkt).solve(rhs)
        except RuntimeError:  # singular: dependent active rows
            continue
        if not np.all(np.isfinite(sol)):
            continue
        xp, nu = sol[:n], sol[n:n + n_eq]
        z = np.zeros(G.shape[0])
        z[active] = np.maximum(sol[n + n_eq:], 0.0)
        res = _qp_residuals(Pq, q, C, G, h, xp, nu, z)
        if all(v <= strict for v in res.values()):
            return xp, nu, z
    return None


def _check(backend: str, status: str, residuals: dict[str, float], tol: float) -> None:
    worst = max(residuals, key=lambda k: residuals[k])
    if not residuals[worst] <= tol:
        raise SolverError(
            backend, status, f"not verified: {worst} residual {residuals[worst]:.3g} > tolerance {tol:.3g}"
        )


def sparse_attack(
    mdp: MDP | SparseMDP,
    epsilon: float,
    target: np.ndarray | None = None,
    accuracy: Accuracy = DEFAULT,
) -> SparseAttack:
    """R̂ = A(R̄, π†, ε) by the sparse advantage-form QP (piqp sparse), verified."""
    import piqp

    eps = check_epsilon(epsilon)
    m = as_sparse(mdp)
    if target is None:
        if m.target is None:
            raise InvalidInput("no target policy given and the MDP carries none")
        tgt = m.target
    else:
        tgt = check_target(target, m.n_states, m.n_actions)
    t0 = time.perf_counter()
    nb = sparse_neighbours(m, tgt)
    Pq, q, C, G, h = _attack_matrices(nb, eps)
    solver = piqp.SparseSolver()
    s = solver.settings
    s.eps_abs = s.eps_rel = accuracy.eps
    s.eps_duality_gap_abs = s.eps_duality_gap_rel = accuracy.eps
    s.max_iter = 500
    s.verbose = False
    S, A = m.n_states, m.n_actions
    solver.setup(Pq, q, C, np.zeros(S), G, None, h)
    status = solver.solve()
    name = "sparse-piqp"
    status_text = str(status).split(".")[-1]
    if status != piqp.PIQP_SOLVED:
        raise SolverError(name, status_text, "no optimal solution")
    res = solver.result
    x, nu, z = np.array(res.x), np.array(res.y), np.array(res.z_u)
    scale = m.scale + eps / float(np.min(nb.mu_at_state, initial=1.0))
    residuals = _qp_residuals(Pq, q, C, G, h, x, nu, z)
    _check(name, status_text, residuals, accuracy.verify(scale))
    polished = _polish(Pq, q, C, G, h, x, accuracy, scale)
    if polished is not None:
        x, nu, z = polished
        residuals = _qp_residuals(Pq, q, C, G, h, x, nu, z)
    poisoned = x[: S * A].reshape(S, A)
    # Feasibility in the original formulation: the neighbour gaps of R̂, recomputed exactly.
    gaps = nb.gaps(poisoned)
    residuals["original_primal"] = float(max(0.0, eps - float(np.min(gaps, initial=eps))))
    tol = accuracy.verify(scale)
    _check(name, status_text, residuals, tol)
    lam = np.maximum(z, 0.0) / nb.mu_at_state  # duals of Φ_k R ≤ −ε (rows were divided by μ_k(s))
    return SparseAttack(
        mdp=mdp,
        target=np.array(tgt, dtype=np.int64),
        epsilon=eps,
        poisoned=poisoned,
        duals=lam,
        nb=nb,
        backend=name,
        status="optimal",
        residuals=residuals,
        solve_time=time.perf_counter() - t0,
    )


# ----------------------------------------------------------------------------- the defense


def sparse_recover_target(poisoned: MDP | SparseMDP) -> Recovered:
    """π† as the unique optimal policy of R̂, its neighbours and ε̂ (sparse, exact)."""
    m = as_sparse(poisoned)
    target = sparse_optimal_policy(m)
    nb = sparse_neighbours(m, target)
    return unique_target(target, nb, nb.gaps(m.R), m.scale)


def _defense_lp(nb: SparseNeighbours, rows: np.ndarray):
    """x = [ψ (S·A); y (S)] ≥ 0:  min −⟨ψ, R̂⟩  s.t. Bellman flow, y-equations, advantage ≥ 0 on Θ."""
    from rdverify.solvers.problem import LinearProgram

    m = nb.mdp
    S, A, gamma = m.n_states, m.n_actions, m.gamma
    n = S * A
    E = sp.kron(sp.identity(S), np.ones((1, A)), format="csr")
    flow = E - gamma * m.P.T
    t_rows = _target_rows(S, A, nb.target)
    sel_t = sp.csr_matrix((np.ones(S), (np.arange(S), t_rows)), shape=(S, n))
    P_t = m.P[t_rows]
    A_eq = sp.vstack(
        [sp.hstack([flow, sp.csr_matrix((S, S))]), sp.hstack([-sel_t, sp.identity(S) - gamma * P_t])],
        format="csr",
    )
    b_eq = np.concatenate([(1.0 - gamma) * m.sigma, np.zeros(S)])
    rows = np.asarray(rows, dtype=np.int64)
    G = h = None
    if rows.size:
        s_idx, a_idx = nb.s_idx[rows], nb.a_idx[rows]
        sa = s_idx * A + a_idx
        K = rows.size
        sel_k = sp.csr_matrix((np.ones(K), (np.arange(K), sa)), shape=(K, n))
        e_s = sp.csr_matrix((np.ones(K), (np.arange(K), s_idx)), shape=(K, S))
        G = -sp.hstack([sel_k, gamma * m.P[sa] - e_s], format="csr")
        h = np.zeros(K)
    c = np.concatenate([-m.R.ravel(), np.zeros(S)])
    return LinearProgram(c=c, A_eq=A_eq, b_eq=b_eq, G=G, h=h, scale=m.scale)


def sparse_defend(
    poisoned: MDP | SparseMDP,
    epsilon_defense: float | None = math.inf,
    epsilon_known: float | None = None,
    tolerance: float = TIGHT_SET_TOLERANCE,
    accuracy: Accuracy = DEFAULT,
    recovered: Recovered | None = None,
) -> Defense:
    """πD of P2a/P2b through the sparse LP (guessed basis, HiGHS simplex or piqp IPM), verified."""
    from rdverify.core.occupancy import policy_from_occupancy
    from rdverify.pipelines.defense import defense_mode, tight_set_for
    from rdverify.solvers.certification import verify_lp

    mode, eps_d, eps_known, tol = defense_mode(epsilon_defense, epsilon_known, tolerance)
    t0 = time.perf_counter()
    rec = recovered if recovered is not None and isinstance(recovered.nb, SparseNeighbours) else None
    if rec is None:
        rec = sparse_recover_target(poisoned) if recovered is None else _resparse(poisoned, recovered)
    epsilon, rows = tight_set_for(rec, mode, eps_d, eps_known, tol)
    problem = _defense_lp(rec.nb, rows)
    raw = _solve_defense_lp(problem, rec, rows, accuracy)
    name = "sparse-" + raw.backend
    sol = verify_lp(problem, _renamed(raw, name), accuracy)
    S, A = rec.nb.mdp.n_states, rec.nb.mdp.n_actions
    psi = np.maximum(sol.x[: S * A], 0.0).reshape(S, A)
    # Feasibility in the original formulation: Γ on Θ recomputed exactly from ψ.
    residuals = dict(sol.residuals)
    if rows.size:
        gamma_vals = rec.nb.alignment(psi, rows)
        residuals["original_alignment"] = float(max(0.0, -float(np.min(gamma_vals))))
        _check(name, sol.status, residuals, accuracy.verify(problem.scale))
    return Defense(
        mdp=poisoned,
        recovered=rec,
        mode=mode,
        epsilon=float(epsilon),
        epsilon_defense=eps_d,
        tolerance=tol,
        tight_rows=rows,
        psi=psi,
        policy=policy_from_occupancy(psi),
        objective=float(np.sum(psi * poisoned.R)),
        backend=name,
        status=sol.status,
        residuals=residuals,
        solve_time=time.perf_counter() - t0,
    )


SIMPLEX_MAX_STATES = 400
"""Up to this size a guessed basis that is not optimal is repaired by HiGHS's warm-started simplex
(an exact vertex, cheap there); beyond it piqp's sparse interior-point solver is tried first."""


def _solve_defense_lp(problem, rec: Recovered, rows: np.ndarray, accuracy: Accuracy):
    """The guessed optimal basis first (every Γ of Θ active; sparse LU per vertex), then a solver.

    The guess is only accepted if it is primal and dual feasible.  Otherwise: on small MDPs
    HiGHS's simplex warm-started from the guess; on larger ones piqp's sparse interior-point
    solver (measured on sparse-grid: 1.2 s at 2,500 states and 11 s at 10,000, where the
    warm-started simplex needs ~10⁴ pivots, ≈ 240 s, at 2,500 and HiGHS's IPX 15 s at 2,500),
    whose answer (no crossover) is kept only if it passes :func:`verify_lp` and the exact
    recomputation of Γ on Θ; if it does not, the warm-started simplex runs after all.  The
    caller verifies whichever answer is returned, with the same tolerances.
    """
    from rdverify.solvers.activeset import lp_from_basis_sparse

    nb = rec.nb
    S, A = nb.mdp.n_states, nb.mdp.n_actions
    t0 = time.perf_counter()
    tight_cols = nb.s_idx[rows] * A + nb.a_idx[rows]
    sol, _ = lp_from_basis_sparse(problem, S, A, nb.target, tight_cols, S * A + np.arange(S))
    if sol is not None:
        import dataclasses

        return dataclasses.replace(sol, solve_time=time.perf_counter() - t0)
    rejected = ""
    if S > SIMPLEX_MAX_STATES:
        ipm = _defense_ipm(problem, rec, rows, accuracy)
        if isinstance(ipm, str):
            rejected = ipm
        else:
            return _renamed(ipm, "tight-basis->" + ipm.backend)
    # Not optimal: HiGHS's simplex, warm-started from the guessed basis.
    from rdverify.solvers.highspy_ import solve_lp_highspy

    basic = np.sort(np.concatenate([np.arange(S) * A + nb.target, tight_cols, S * A + np.arange(S)]))
    fb = solve_lp_highspy(problem, accuracy, basic)
    if rejected:
        fb = _with_info(fb, {"rejected": rejected})
    return _renamed(fb, "tight-basis->" + (rejected and "piqp-rejected->") + fb.backend)


def _with_info(sol, extra: dict):
    import dataclasses

    return dataclasses.replace(sol, info={**sol.info, **extra})


def _defense_ipm(problem, rec: Recovered, rows: np.ndarray, accuracy: Accuracy):
    """piqp's sparse IPM answer if it passes the full verification, else the reason (a str)."""
    from rdverify.solvers.certification import verify_lp
    from rdverify.solvers.piqp_ import solve_lp_piqp_sparse

    sol = solve_lp_piqp_sparse(problem, accuracy)
    try:
        checked = verify_lp(problem, sol, accuracy)
    except SolverError as exc:
        return str(exc)
    S, A = rec.nb.mdp.n_states, rec.nb.mdp.n_actions
    if rows.size:
        psi = np.maximum(checked.x[: S * A], 0.0).reshape(S, A)
        worst = float(max(0.0, -float(np.min(rec.nb.alignment(psi, rows)))))
        if not worst <= accuracy.verify(problem.scale):
            return f"original_alignment residual {worst:.3g}"
    return sol


def _renamed(sol, name: str):
    import dataclasses

    return dataclasses.replace(sol, backend=name)


def _resparse(poisoned, recovered: Recovered) -> Recovered:
    """A Recovered computed by the dense core, re-expressed with sparse neighbours."""
    nb = sparse_neighbours(poisoned, recovered.target)
    return Recovered(recovered.target, nb, recovered.gaps, recovered.epsilon_hat)
