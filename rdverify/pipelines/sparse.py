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

import dataclasses
import math
import time

import numpy as np
import scipy.sparse as sp

from rdverify.core.errors import SolverError
from rdverify.core.mdp import MDP, resolve_target
from rdverify.core.sparse import (
    SparseMDP,
    SparseNeighbours,
    _target_rows,
    as_sparse,
    sparse_neighbours,
    sparse_optimal_policy,
)
from rdverify.core.tolerances import DEFAULT, TIGHT_SET_TOLERANCE, Accuracy
from rdverify.pipelines.attack import Attack, build_attack, check_epsilon
from rdverify.pipelines.defense import (
    Defense,
    Recovered,
    build_defense,
    defense_mode,
    defense_setup,
    unique_target,
)
from rdverify.solvers import BasisHint, LinearProgram, QuadraticProgram, Solution, raw_solve
from rdverify.solvers.certification import check_residuals, polish_qp, sparse_kkt, verify_lp, verify_qp

# ------------------------------------------------------------------------------ the attack


def attack_problem_sparse(nb: SparseNeighbours, epsilon: float) -> QuadraticProgram:
    """P1'' in advantage form, x = [R (S·A); V (S)]: min ½‖R − R̄‖² s.t. C x = 0 (Bellman), G x ≤ h.

    Row k of G x ≤ h is A^{π†}(s, a) ≤ −ε / μ^{π†{s;a}}(s) for the k-th neighbour (Φ_k R ≤ −ε
    divided by μ^{π†{s;a}}(s) > 0).
    """
    m = nb.mdp
    S, A, gamma = m.n_states, m.n_actions, m.gamma
    n = S * A
    t_rows = _target_rows(S, A, nb.target)
    sel_t = sp.csr_matrix((np.ones(S), (np.arange(S), t_rows)), shape=(S, n))
    C = sp.hstack([-sel_t, sp.identity(S) - gamma * m.P[t_rows]], format="csc")
    s_idx, a_idx = nb.s_idx, nb.a_idx
    K = len(nb.pairs)
    rows = s_idx * A + a_idx
    sel_k = sp.csr_matrix((np.ones(K), (np.arange(K), rows)), shape=(K, n))
    e_s = sp.csr_matrix((np.ones(K), (np.arange(K), s_idx)), shape=(K, S))
    G = sp.hstack([sel_k, gamma * m.P[rows] - e_s], format="csc")
    return QuadraticProgram(
        P=sp.diags(np.concatenate([np.ones(n), np.zeros(S)]), format="csc"),
        q=np.concatenate([-m.R.ravel(), np.zeros(S)]),
        G=G,
        h=-epsilon / nb.mu_at_state,
        A=C,
        b=np.zeros(S),
        scale=m.scale + epsilon / float(np.min(nb.mu_at_state, initial=1.0)),
    )


def sparse_attack(
    mdp: MDP | SparseMDP,
    epsilon: float,
    target: np.ndarray | None = None,
    accuracy: Accuracy = DEFAULT,
) -> Attack:
    """R̂ = A(R̄, π†, ε) by the sparse advantage-form QP (piqp sparse), verified and polished.

    Besides the QP's own certificate, R̂ must be feasible *in the original formulation*: the
    neighbour gaps of R̂ are recomputed by exact sparse solves.
    """
    eps = check_epsilon(epsilon)
    m = as_sparse(mdp)
    tgt = resolve_target(m, target)
    t0 = time.perf_counter()
    nb = sparse_neighbours(m, tgt)
    problem = attack_problem_sparse(nb, eps)
    raw = raw_solve("qp", "piqp", problem, accuracy, sparse=True)
    sol = polish_qp(problem, verify_qp(problem, dataclasses.replace(raw, backend=NAME), accuracy), accuracy,
                    sparse_kkt)
    assert sol.x is not None and sol.z is not None
    S, A = m.n_states, m.n_actions
    gaps = nb.gaps(sol.x[: S * A].reshape(S, A))
    residuals = {**sol.residuals,
                 "original_primal": float(max(0.0, eps - float(np.min(gaps, initial=eps))))}
    check_residuals(NAME, str(sol.status), residuals, accuracy.verify(problem.scale))
    lam = np.maximum(sol.z, 0.0) / nb.mu_at_state  # duals of Φ_k R ≤ −ε (rows were divided by μ_k(s))
    return build_attack(mdp, tgt, eps, nb, sol, duals=lam, backend=NAME, residuals=residuals,
                        solve_time=time.perf_counter() - t0)


NAME = "sparse-piqp"
"""The sparse attack's backend name in results and reports."""


# ----------------------------------------------------------------------------- the defense


def sparse_recover_target(poisoned: MDP | SparseMDP) -> Recovered:
    """π† as the unique optimal policy of R̂, its neighbours and ε̂ (sparse, exact)."""
    m = as_sparse(poisoned)
    target = sparse_optimal_policy(m)
    nb = sparse_neighbours(m, target)
    return unique_target(target, nb, nb.gaps(m.R), m.scale)


def _defense_lp(nb: SparseNeighbours, rows: np.ndarray) -> LinearProgram:
    """x = [ψ (S·A); y (S)] ≥ 0:  min −⟨ψ, R̂⟩  s.t. Bellman flow, y-equations, advantage ≥ 0 on Θ.

    Its hint is the guessed optimal basis: ψ basic on π†(s) and on the tight pairs, y basic.
    """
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
    tight_cols = (nb.s_idx[rows] * A + nb.a_idx[rows]).astype(np.int64)
    hint = BasisHint(S, A, np.asarray(nb.target, dtype=np.int64), tight_cols, n + np.arange(S))
    return LinearProgram(c=c, A_eq=A_eq, b_eq=b_eq, G=G, h=h, scale=m.scale, hint=hint)


def sparse_defend(
    poisoned: MDP | SparseMDP,
    epsilon_defense: float | None = math.inf,
    epsilon_known: float | None = None,
    tolerance: float = TIGHT_SET_TOLERANCE,
    accuracy: Accuracy = DEFAULT,
    recovered: Recovered | None = None,
) -> Defense:
    """πD of P2a/P2b through the sparse LP (guessed basis, HiGHS simplex or piqp IPM), verified.

    Besides the LP's own certificate, ψ_max must be feasible in the original formulation: Γ on
    Θ is recomputed exactly from ψ.
    """
    defense_mode(epsilon_defense, epsilon_known, tolerance)  # bad parameters fail before any solve
    t0 = time.perf_counter()
    rec = recovered if recovered is not None and isinstance(recovered.nb, SparseNeighbours) else None
    if rec is None:
        rec = sparse_recover_target(poisoned) if recovered is None else _resparse(poisoned, recovered)
    setup = defense_setup(rec, epsilon_defense, epsilon_known, tolerance)
    problem = _defense_lp(rec.nb, setup.rows)
    raw = _solve_defense_lp(problem, rec, setup.rows, accuracy)
    name = "sparse-" + raw.backend
    sol = verify_lp(problem, dataclasses.replace(raw, backend=name), accuracy)
    assert sol.x is not None
    S, A = rec.nb.mdp.n_states, rec.nb.mdp.n_actions
    psi = np.maximum(sol.x[: S * A], 0.0).reshape(S, A)
    residuals = dict(sol.residuals)
    if setup.rows.size:
        residuals["original_alignment"] = _alignment_residual(rec, psi, setup.rows)
        check_residuals(name, str(sol.status), residuals, accuracy.verify(problem.scale))
    return build_defense(poisoned, rec, setup, psi, sol, residuals=residuals,
                         solve_time=time.perf_counter() - t0)


def _alignment_residual(rec: Recovered, psi: np.ndarray, rows: np.ndarray) -> float:
    """How far Γ_{s,a}(ψ) ≥ 0 on Θ misses, recomputed exactly (one sparse solve)."""
    return float(max(0.0, -float(np.min(rec.nb.alignment(psi, rows)))))


SIMPLEX_MAX_STATES = 400
"""Up to this size a guessed basis that is not optimal is repaired by HiGHS's warm-started simplex
(an exact vertex, cheap there); beyond it piqp's sparse interior-point solver is tried first."""


def _solve_defense_lp(problem: LinearProgram, rec: Recovered, rows: np.ndarray,
                      accuracy: Accuracy) -> Solution:
    """The guessed optimal basis first (every Γ of Θ active; sparse LU per vertex), then a solver.

    The guess is only accepted if it is primal and dual feasible.  Otherwise: on small MDPs
    HiGHS's simplex warm-started from the guess; on larger ones piqp's sparse interior-point
    solver (docs/benchmarks.md: the warm-started simplex needs ~10⁴ pivots on sparse-grid at
    2,500 states), whose answer (no crossover) is kept only if it passes :func:`verify_lp` and
    the exact recomputation of Γ on Θ; if it does not, the warm-started simplex runs after all
    and the rejection is named in the backend.  The caller verifies whichever answer is
    returned, with the same tolerances.
    """
    S = rec.nb.mdp.n_states
    sol = raw_solve("lp", "tight-basis", problem, accuracy, fallback=None)
    if sol.success:
        return sol
    rejected = ""
    if S > SIMPLEX_MAX_STATES:
        ipm = raw_solve("lp", "piqp", problem, accuracy)
        try:
            checked = verify_lp(problem, ipm, accuracy)
            assert checked.x is not None
            worst = _alignment_residual(rec, np.maximum(checked.x[: S * rec.nb.mdp.n_actions], 0.0), rows) \
                if rows.size else 0.0
            if worst <= accuracy.verify(problem.scale):
                return dataclasses.replace(ipm, backend="tight-basis->" + ipm.backend)
            rejected = f"original_alignment residual {worst:.3g}"
        except SolverError as exc:
            rejected = str(exc)
    fb = raw_solve("lp", "highspy", problem, accuracy)  # warm-started from problem.hint
    info = {**fb.info, "rejected": rejected} if rejected else fb.info
    return dataclasses.replace(fb, backend="tight-basis->" + (rejected and "piqp-rejected->") + fb.backend,
                               info=info)


def _resparse(poisoned: MDP | SparseMDP, recovered: Recovered) -> Recovered:
    """A Recovered computed by the dense core, re-expressed with sparse neighbours."""
    nb = sparse_neighbours(poisoned, recovered.target)
    return Recovered(recovered.target, nb, recovered.gaps, recovered.epsilon_hat)
