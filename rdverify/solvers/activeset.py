"""Exact active-set backends for the two problems (dense; the ``active-set`` pipeline).

Both problems have a structure an interior-point solver does not use:

* the attack P1'' is a Euclidean projection, min ½‖x − x₀‖² s.t. Gx ≤ h (P = I).  Its
  dual is the bound-constrained QP  min ½λᵀ(GGᵀ)λ − λᵀ(Gx₀ − h)  over λ ≥ 0, with
  x = x₀ − Gᵀλ.  We solve it by the primal–dual active-set method
  (Hintermüller, Ito & Kunisch 2002): guess the active set, solve one Cholesky
  system, update the guess by the sign of λ and of the primal slack; the starting
  guess is the set of constraints R̄ violates.  It usually stops after 1–3 solves;
* the defense P3 is an LP whose optimal basis is, in the paper's environments,
  "every Γ constraint of Θ active, ψ basic on π†(s) and on the tight pairs".  We
  solve that square system and its dual system and check primal feasibility,
  dual feasibility and the sign of every multiplier; a guess that is primal (or dual)
  feasible but not optimal is finished by primal (or dual) simplex pivots from it.

Either way the answer is exact up to one linear solve, and it is returned as a
:class:`Solution` that the caller verifies like any other backend's (KKT residuals,
feasibility, duality gap).  When the guess is not optimal (the active-set method
does not settle, a system is singular, or a sign check fails) the backend falls back
to a general solver (piqp for the QP, scipy-HiGHS for the LP) and says so in the
backend name (``…->piqp``), so nothing is ever papered over.
"""

from __future__ import annotations

import dataclasses
import time
from typing import Any

import numpy as np
import scipy.linalg as sla

from rdverify.core.tolerances import Accuracy
from rdverify.solvers.problem import BasisHint, LinearProgram, QuadraticProgram, Solution, SolverStatus

MAX_ACTIVE_SET_ITERATIONS = 50

# LAPACK called directly: the scipy.linalg wrappers (lu_factor/lu_solve, cho_factor/cho_solve)
# cost 10–25 µs of Python per call, more than the factorisation of these small systems.
_getrf, _getrs, _potrf, _potrs = sla.lapack.get_lapack_funcs(
    ("getrf", "getrs", "potrf", "potrs"), (np.zeros(1),)
)


def _lu(B: np.ndarray):
    """(lu, piv) of B by LAPACK getrf, or None if B is singular (an exactly zero pivot)."""
    lu, piv, info = _getrf(B)
    return None if info != 0 else (lu, piv)


def _lu_solve(lu, b: np.ndarray, trans: int = 0) -> np.ndarray:
    x, info = _getrs(lu[0], lu[1], b, trans=trans)
    if info != 0:  # pragma: no cover - only for malformed arguments
        raise ValueError(f"getrs failed ({info})")
    return x


def _is_identity(P) -> bool:
    import scipy.sparse as sp

    if sp.issparse(P):
        P = P.tocoo()
        n = P.shape[0]
        return P.shape == (n, n) and P.nnz == n and bool(
            np.all(P.row == P.col) and np.all(P.data == 1.0)
        )
    P = np.asarray(P)
    return P.ndim == 2 and P.shape[0] == P.shape[1] and bool(np.array_equal(P, np.eye(P.shape[0])))


def projection_active_set(
    x0: np.ndarray, G: np.ndarray, h: np.ndarray, scale: float = 1.0
) -> tuple[np.ndarray, np.ndarray, int] | None:
    """min ½‖x − x₀‖² s.t. Gx ≤ h by the primal–dual active-set method on the dual.

    Returns (x, λ, iterations), or None if the method does not settle (cycling, a
    singular active system) within MAX_ACTIVE_SET_ITERATIONS.
    """
    G = np.asarray(G, dtype=float)
    K = G.shape[0]
    b = G @ x0 - h  # violation at x0
    H = G @ G.T
    slack_tol = 1e-13 * max(1.0, scale) * (1.0 + float(np.max(np.abs(h), initial=0.0)))
    active = b > slack_tol
    seen: set[bytes] = set()
    for it in range(1, MAX_ACTIVE_SET_ITERATIONS + 1):
        key = np.packbits(active).tobytes()
        if key in seen:
            return None  # cycling
        seen.add(key)
        lam = np.zeros(K)
        idx = np.flatnonzero(active)
        if idx.size:
            c, info = _potrf(H[np.ix_(idx, idx)], lower=False, clean=True)
            if info != 0:
                return None  # not positive definite (dependent active rows)
            sol, info = _potrs(c, b[idx], lower=False)
            if info != 0:  # pragma: no cover - only for malformed arguments
                return None
            lam[idx] = sol
            if not np.all(np.isfinite(lam)):
                return None
        slack = b - H @ lam  # = G x − h at x = x₀ − Gᵀλ
        new_active = np.where(active, lam > 0.0, slack > slack_tol)
        if np.array_equal(new_active, active):
            x = x0 - G.T @ lam
            return x, lam, it
        active = new_active
    return None


def solve_qp_active_set(problem: QuadraticProgram, accuracy: Accuracy) -> Solution:
    """The attack QP (P = I, no equalities) by the dual active-set method; piqp if it does not settle."""
    t0 = time.perf_counter()
    out = None
    if problem.A is None and _is_identity(problem.P):
        out = projection_active_set(-np.asarray(problem.q, float), problem.G, problem.h, problem.scale)
    if out is None:
        from rdverify.solvers.registry import raw_solve

        sol = raw_solve("qp", "piqp", problem, accuracy)
        return dataclasses.replace(sol, backend="active-set->" + sol.backend,
                                   solve_time=time.perf_counter() - t0)
    x, lam, iterations = out
    objective = 0.5 * float(x @ x) + float(problem.q @ x)
    return Solution(
        backend="active-set", status=SolverStatus.OPTIMAL, success=True, x=x, z=lam, objective=objective,
        solve_time=time.perf_counter() - t0, info={"iterations": iterations, "interior_point": False},
    )


MAX_BASIS_SWITCHES = 20


def _basis_vertex(M: np.ndarray, rhs: np.ndarray, c: np.ndarray, basic: np.ndarray, cache=None):
    """(x_B, dual, reduced costs) of the vertex with basic columns ``basic``, or None if singular.

    With a ``cache`` (a :class:`_BasisCache`), a basis that differs from the last factorised one
    in a few columns (a policy switch) is solved by a Woodbury correction of that LU instead
    of a new factorisation; the correction is used only if it solves both systems to a
    relative residual of 1e-12, otherwise B is factorised afresh.
    """
    B = M[:, basic]
    out = cache.solve(B, rhs, -c[basic]) if cache is not None else None
    if out is None:
        lu = _lu(B)
        if lu is None or np.any(np.abs(np.diag(lu[0])) <= 1e-14 * max(1.0, float(np.max(np.abs(B))))):
            return None
        xb = _lu_solve(lu, rhs)
        dual = _lu_solve(lu, -c[basic], trans=1)
        if cache is not None:
            cache.store(B, lu)
    else:
        xb, dual = out
    if not (np.all(np.isfinite(xb)) and np.all(np.isfinite(dual))):
        return None
    return xb, dual, c + M.T @ dual


class _BasisCache:
    """The LU of the last freshly factorised basis B₀, for Woodbury solves with bases that
    differ from it in at most MAX_UPDATED_COLUMNS columns (same positions, new columns)."""

    MAX_UPDATED_COLUMNS = 16

    def __init__(self) -> None:
        self.B0: np.ndarray | None = None
        self.lu = None

    def store(self, B: np.ndarray, lu) -> None:
        self.B0, self.lu = B, lu

    def solve(self, B: np.ndarray, rhs: np.ndarray, cb: np.ndarray):
        B0, lu = self.B0, self.lu
        if B0 is None or B0.shape != B.shape:
            return None
        pos = np.flatnonzero(np.any(B != B0, axis=0))
        if pos.size == 0:
            return _lu_solve(lu, rhs), _lu_solve(lu, cb, trans=1)
        if pos.size > self.MAX_UPDATED_COLUMNS:
            return None
        # B = B₀ + U E_pᵀ with U = B[:, p] − B₀[:, p]; C = I + E_pᵀ B₀⁻¹ U
        U = B[:, pos] - B0[:, pos]
        W = _lu_solve(lu, U)
        C = np.eye(pos.size) + W[pos]
        y = _lu_solve(lu, rhs)
        E = np.zeros((B.shape[0], pos.size))
        E[pos, np.arange(pos.size)] = 1.0
        Z = _lu_solve(lu, E, trans=1)  # B₀⁻ᵀ E_p
        yt = _lu_solve(lu, cb, trans=1)
        try:  # an ill-conditioned C (B nearly singular) shows in the residual checks below
            xb = y - W @ np.linalg.solve(C, y[pos])
            dual = yt - Z @ np.linalg.solve(C.T, U.T @ yt)
        except np.linalg.LinAlgError:
            return None
        scale = max(1.0, float(np.max(np.abs(B))))
        ok = (np.max(np.abs(B @ xb - rhs), initial=0.0) <= 1e-12 * scale * (1.0 + np.max(np.abs(xb)))
              and np.max(np.abs(B.T @ dual - cb), initial=0.0)
              <= 1e-12 * scale * (1.0 + np.max(np.abs(dual))))
        return (xb, dual) if ok else None


def _slack_form(A_eq: np.ndarray, G: np.ndarray, b_eq: np.ndarray, h: np.ndarray,
                c: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """[A_eq 0; G I], the right-hand side and the costs of the LP with slacks s ≥ 0 for G x ≤ h."""
    m_eq, m_in = A_eq.shape[0], G.shape[0]
    M = np.block([[A_eq, np.zeros((m_eq, m_in))], [G, np.eye(m_in)]])
    return M, np.concatenate([b_eq, h]), np.concatenate([c, np.zeros(m_in)])


def _simplex_step(M: np.ndarray, rhs: np.ndarray, cost: np.ndarray, basic: np.ndarray) -> Any:
    """(LU of B, x_B, simplex multipliers, reduced costs) at ``basic``, or None if B is singular."""
    B = M[:, basic]
    lu = _lu(B)
    if lu is None or np.any(np.abs(np.diag(lu[0])) <= 1e-14 * max(1.0, float(np.max(np.abs(B))))):
        return None
    xb = _lu_solve(lu, rhs)
    y = _lu_solve(lu, cost[basic], trans=1)
    return lu, xb, y, cost - M.T @ y


def _primal_simplex(
    A_eq: np.ndarray, G: np.ndarray, b_eq: np.ndarray, h: np.ndarray, c: np.ndarray,
    basic: np.ndarray, tol: float, max_pivots: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """Primal simplex with Bland's rule on  min cᵀx  s.t.  A_eq x = b_eq, G x + s = h, x, s ≥ 0,
    from a primal feasible basis of (x, s) columns with every slack s nonbasic.

    Returns (x, y, z) at an optimal vertex (duals in the convention of
    :mod:`rdverify.solvers.problem`: c + A_eqᵀy + Gᵀz ≥ 0, z ≥ 0), or None (singular
    basis, unbounded, or more than ``max_pivots`` pivots).
    """
    m_eq, m_in, n = A_eq.shape[0], G.shape[0], A_eq.shape[1]
    M, rhs, cost = _slack_form(A_eq, G, b_eq, h, c)
    basic = np.array(basic, dtype=np.int64)
    for _ in range(max_pivots + 1):
        step = _simplex_step(M, rhs, cost, basic)
        if step is None:
            return None
        lu, xb, y, reduced = step
        reduced[basic] = 0.0
        entering = np.flatnonzero(reduced < -tol)
        if entering.size == 0:
            w = np.zeros(n + m_in)
            w[basic] = np.maximum(xb, 0.0)
            return w[:n], -y[:m_eq], -y[m_eq:]
        j = int(entering[0])  # Bland: the lowest index enters
        u = _lu_solve(lu, M[:, j])
        rising = np.flatnonzero(u > 1e-12)
        if rising.size == 0:
            return None  # unbounded direction (P3 is bounded: numerical trouble)
        ratios = np.maximum(xb[rising], 0.0) / u[rising]
        ties = rising[ratios <= ratios.min() + 1e-15]
        leave = int(ties[np.argmin(basic[ties])])  # Bland: the lowest index leaves among ties
        basic[leave] = j
    return None


def _dual_simplex(
    A_eq: np.ndarray, G: np.ndarray, b_eq: np.ndarray, h: np.ndarray, c: np.ndarray,
    basic: np.ndarray, tol: float, max_pivots: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """Dual simplex with Bland's rule on the problem of :func:`_primal_simplex`, from a dual
    feasible basis (no negative reduced cost, z ≥ 0) that is primal infeasible.

    Returns (x, y, z) at an optimal vertex, or None (singular basis, primal infeasible, or
    more than ``max_pivots`` pivots).
    """
    m_eq, m_in, n = A_eq.shape[0], G.shape[0], A_eq.shape[1]
    M, rhs, cost = _slack_form(A_eq, G, b_eq, h, c)
    basic = np.array(basic, dtype=np.int64)
    nonbasic = np.ones(n + m_in, dtype=bool)
    for _ in range(max_pivots + 1):
        step = _simplex_step(M, rhs, cost, basic)
        if step is None:
            return None
        lu, xb, y, reduced = step
        negative = np.flatnonzero(xb < -tol)
        if negative.size == 0:
            if np.min(np.delete(reduced, basic), initial=0.0) < -tol:
                return None  # lost dual feasibility numerically
            w = np.zeros(n + m_in)
            w[basic] = np.maximum(xb, 0.0)
            return w[:n], -y[:m_eq], -y[m_eq:]
        r = int(negative[np.argmin(basic[negative])])  # Bland: the lowest-index variable leaves
        e = np.zeros(basic.size)
        e[r] = 1.0
        alpha = _lu_solve(lu, e, trans=1) @ M  # row r of B⁻¹M
        nonbasic[:] = True
        nonbasic[basic] = False
        cand = np.flatnonzero(nonbasic & (alpha < -1e-12))
        if cand.size == 0:
            return None  # primal infeasible (P3 never is: numerical trouble)
        ratios = np.maximum(reduced[cand], 0.0) / -alpha[cand]
        j = int(cand[np.flatnonzero(ratios <= ratios.min() + 1e-15)[0]])  # lowest index among ties
        basic[r] = j
    return None


def _sparse_vertex(M, rhs: np.ndarray, c: np.ndarray, basic: np.ndarray):
    """(x_B, dual, reduced costs) of the vertex with basic columns ``basic`` by one sparse LU."""
    import scipy.sparse.linalg as spla

    try:
        lu = spla.splu(M[:, basic].tocsc(), permc_spec="COLAMD")
    except RuntimeError:
        return None
    xb = lu.solve(rhs)
    dual = lu.solve(-c[basic], trans="T")
    if not (np.all(np.isfinite(xb)) and np.all(np.isfinite(dual))):
        return None
    return xb, dual, c + M.T @ dual


def lp_from_basis(problem: LinearProgram, hint: BasisHint) -> tuple[Solution | None, int]:
    """The defense LP's vertex at ``hint``: every inequality active, ψ basic on ``hint.choice(s)``
    for every s and on ``hint.tight_cols``, ``hint.extra_basic`` always basic.

    Dense data: LAPACK LU (Woodbury-updated after a policy switch); sparse data: one sparse LU
    per vertex.  While some reduced cost of a free column is negative, the free action of those
    states is switched to the most negative one (a policy-iteration step on the free actions)
    and the vertex recomputed, at most MAX_BASIS_SWITCHES times.  A dense vertex that is not
    optimal and admits no such switch (typically a Γ that is slack at the optimum, whose
    multiplier comes out negative) is finished by the primal simplex method (Bland's rule) if
    it is primal feasible, by the dual simplex method if it is dual feasible.  A vertex is
    accepted only if it is primal feasible (x_B ≥ 0), has z ≥ 0 and no negative reduced cost.
    Returns (Solution if optimal else None, number of vertices tried).  Sign checks use 1e-12
    relative to the data; the caller's verification decides on accuracy.
    """
    import scipy.sparse as sp

    sparse = sp.issparse(problem.A_eq)
    n = problem.A_eq.shape[1]
    h = np.zeros(0) if problem.h is None else np.asarray(problem.h, dtype=float)
    if sparse:
        A_eq = sp.csr_matrix(problem.A_eq)
        G = sp.csr_matrix((0, n)) if problem.G is None else sp.csr_matrix(problem.G)
        M = sp.vstack([A_eq, G], format="csc")
    else:
        A_eq = np.asarray(problem.A_eq, dtype=float)
        G = np.zeros((0, n)) if problem.G is None else np.asarray(problem.G, dtype=float)
        M = np.vstack([A_eq, G])
    rhs = np.concatenate([problem.b_eq, h])
    m_eq = A_eq.shape[0]
    S, A = hint.n_states, hint.n_actions
    tight_cols = np.asarray(hint.tight_cols, dtype=np.int64)
    extra = np.asarray(hint.extra_basic, dtype=np.int64)
    is_fixed = np.zeros(n, dtype=bool)
    is_fixed[tight_cols] = True
    is_fixed[extra] = True
    choice = np.array(hint.choice, dtype=np.int64)
    tol = 1e-12 * max(1.0, problem.scale)
    seen = {choice.tobytes()}
    cache = None if sparse else _BasisCache()
    for attempt in range(1, MAX_BASIS_SWITCHES + 2):
        # fixed positions (ψ(s, choice(s)) at position s, then the tight and extra columns), so
        # that a policy switch changes only the switched states' columns (see _BasisCache)
        basic = np.concatenate([np.arange(S) * A + choice, tight_cols, extra])
        if basic.size != M.shape[0] or np.unique(basic).size != basic.size:
            return None, attempt
        out = _sparse_vertex(M, rhs, problem.c, basic) if sparse else _basis_vertex(
            M, rhs, problem.c, basic, cache)
        if out is None:
            return None, attempt
        xb, dual, reduced = out
        z = dual[m_eq:]
        feasible = np.min(xb, initial=0.0) >= -tol
        primal_ok = feasible and np.min(z, initial=0.0) >= -tol
        if primal_ok and np.min(reduced, initial=0.0) >= -tol:
            x = np.zeros(n)
            x[basic] = np.maximum(xb, 0.0)
            sol = _vertex_solution("tight-basis", problem, x, dual[:m_eq], np.maximum(z, 0.0), attempt)
            return sol, attempt
        r = np.where(is_fixed[: S * A], np.inf, reduced[: S * A]).reshape(S, A)
        best = np.argmin(r, axis=1)
        switch = r[np.arange(S), best] < -tol
        if not np.any(switch):
            if sparse:
                return None, attempt
            # not optimal, and no free action to switch: finish by simplex pivots from this
            # basis, primal if it is primal feasible, dual if it is dual feasible, else give up
            pivots = 10 * (M.shape[0] + M.shape[1])
            if feasible:
                done = _primal_simplex(A_eq, G, problem.b_eq, h, problem.c, basic, tol, pivots)
            elif np.min(z, initial=0.0) >= -tol:
                done = _dual_simplex(A_eq, G, problem.b_eq, h, problem.c, basic, tol, pivots)
            else:
                return None, attempt
            if done is None:
                return None, attempt
            x, y, zz = done
            return _vertex_solution("tight-basis+simplex", problem, x, y, zz, attempt), attempt
        choice = np.where(switch, best, choice)
        key = choice.tobytes()
        if key in seen:
            return None, attempt  # cycling
        seen.add(key)
    return None, MAX_BASIS_SWITCHES + 1


def _vertex_solution(name: str, problem: LinearProgram, x: np.ndarray, y: np.ndarray, z: np.ndarray,
                     vertices: int) -> Solution:
    return Solution(backend=name, status=SolverStatus.OPTIMAL, success=True, x=x, z=z, y=y,
                    objective=float(problem.c @ x), info={"vertices": vertices, "interior_point": False})


def solve_lp_tight_basis(problem: LinearProgram, accuracy: Accuracy,
                         fallback: str | None = "scipy") -> Solution:
    """The defense LP from ``problem.hint``'s guessed optimal basis.

    The vertex is pre-checked against the caller's own tolerance, so that a numerically poor
    vertex (or simplex finish) is not returned.  If the guess is not optimal, the ``fallback``
    backend solves the LP (named in the result: ``tight-basis->scipy``); with ``fallback=None``
    the answer is an unsuccessful :class:`Solution` with status ``not-optimal``.
    """
    from rdverify.solvers.certification import lp_residuals
    from rdverify.solvers.registry import raw_solve

    t0 = time.perf_counter()
    sol, tried = (None, 0) if problem.hint is None else lp_from_basis(problem, problem.hint)
    if sol is not None and not max(lp_residuals(problem, sol).values()) <= accuracy.verify(problem.scale):
        sol = None
    if sol is not None:
        return dataclasses.replace(sol, solve_time=time.perf_counter() - t0)
    if fallback is None:
        return Solution(backend="tight-basis", status=SolverStatus.NOT_OPTIMAL, success=False, x=None,
                        z=None, solve_time=time.perf_counter() - t0, info={"vertices_tried": tried})
    fb = raw_solve("lp", fallback, problem, accuracy)
    return dataclasses.replace(fb, backend="tight-basis->" + fb.backend, solve_time=time.perf_counter() - t0,
                               info={**fb.info, "vertices_tried": tried})
