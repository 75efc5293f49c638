"""piqp backend: the QP (dense solver for small problems, sparse when it pays or the data is sparse)
and the LP (sparse interior point, no crossover)."""

from __future__ import annotations

import dataclasses
import time
from typing import Any

import numpy as np
import piqp
import scipy.sparse as sp

from rdverify.core.tolerances import Accuracy
from rdverify.solvers.problem import LinearProgram, QuadraticProgram, Solution, SolverStatus

SPARSE_MIN_VARIABLES = 400
SPARSE_MAX_DENSITY = 0.1
MAX_ITERATIONS = 500


def _status(status: Any) -> tuple[SolverStatus, str]:
    native = str(status).split(".")[-1]
    mapping = {
        "PIQP_SOLVED": SolverStatus.OPTIMAL,
        "PIQP_MAX_ITER_REACHED": SolverStatus.MAX_ITERATIONS,
        "PIQP_PRIMAL_INFEASIBLE": SolverStatus.INFEASIBLE,
        "PIQP_DUAL_INFEASIBLE": SolverStatus.UNBOUNDED,
        "PIQP_NUMERICS": SolverStatus.NUMERICAL_ERROR,
    }
    return mapping.get(native, SolverStatus.UNKNOWN), native


def configure(solver: Any, accuracy: Accuracy) -> Any:
    """The one place piqp's settings are chosen: every tolerance at the solver accuracy."""
    s = solver.settings
    s.eps_abs = s.eps_rel = accuracy.eps
    s.eps_duality_gap_abs = s.eps_duality_gap_rel = accuracy.eps
    s.max_iter = MAX_ITERATIONS
    s.verbose = False
    return solver


def _use_sparse(problem: QuadraticProgram) -> bool:
    G = problem.G
    if sp.issparse(G) or sp.issparse(problem.P) or sp.issparse(problem.A):
        return True
    n = G.shape[1]
    if n < SPARSE_MIN_VARIABLES:
        return False
    return np.count_nonzero(G) / max(1, G.size) < SPARSE_MAX_DENSITY


def solve_qp_piqp(problem: QuadraticProgram, accuracy: Accuracy, sparse: bool | None = None) -> Solution:
    """min ½xᵀPx + qᵀx s.t. Ax = b, Gx ≤ h with piqp; y, z ≥ 0 are the multipliers."""
    use_sparse = _use_sparse(problem) if sparse is None else sparse
    n = problem.q.shape[0]
    A = b = None
    # equilibrate the inequality rows (each scaled to max-abs 1; the multipliers are scaled back):
    # the attack's rows have norm of order μ(s), which can be 1e-5 and makes piqp report a
    # feasible problem infeasible; the answer is certified against the original problem
    if use_sparse:
        solver = configure(piqp.SparseSolver(), accuracy)
        P = sp.csc_matrix(problem.P)
        d, G = _scaled_rows(sp.csr_matrix(problem.G))
        if problem.A is not None:
            A = sp.csc_matrix(problem.A)
    else:
        solver = configure(piqp.DenseSolver(), accuracy)
        P = np.asfortranarray(problem.P.toarray() if sp.issparse(problem.P) else problem.P, dtype=float)
        G = np.asfortranarray(problem.G, dtype=float)
        if problem.A is not None:
            A = np.asfortranarray(problem.A, dtype=float)
        d = _row_scales(G)
        G = np.asfortranarray(G * d[:, None])
    if problem.b is not None:
        b = np.asarray(problem.b, dtype=float)
    t0 = time.perf_counter()
    solver.setup(P, np.asarray(problem.q, dtype=float), A, b, G, None, np.asarray(problem.h, dtype=float) * d)
    raw = solver.solve()
    sol = _solution("piqp" + ("-sparse" if use_sparse else "-dense"), solver, raw, t0, n,
                    with_y=problem.A is not None, with_z=True)
    return sol if sol.z is None else dataclasses.replace(sol, z=sol.z * d)


def _row_scales(G: Any) -> np.ndarray:
    """1 / max|G_k| per row (1 for an all-zero row)."""
    m = abs(G).max(axis=1)
    norms = np.asarray(m.toarray() if sp.issparse(m) else m, dtype=float).ravel()
    return _inverse_norms(norms)


def _inverse_norms(norms: np.ndarray) -> np.ndarray:
    return np.where(norms > 0, 1.0 / np.where(norms > 0, norms, 1.0), 1.0)


def _scaled_rows(G: sp.csr_matrix) -> tuple[np.ndarray, sp.csc_matrix]:
    """(d, diag(d) G as CSC) with d = :func:`_row_scales` of G, from G's CSR arrays directly
    (the same numbers as ``abs(G).max(axis=1)`` and ``sp.diags(d) @ G``, which sums duplicate
    entries and stores no zeros)."""
    if not G.has_canonical_format:
        G = G.copy()
        G.sum_duplicates()
    counts = np.diff(G.indptr)
    rows = np.repeat(np.arange(G.shape[0]), counts)
    norms = np.zeros(G.shape[0])
    np.maximum.at(norms, rows, np.abs(G.data))
    d = _inverse_norms(norms)
    scaled = sp.csr_matrix((G.data * d[rows], G.indices, G.indptr), shape=G.shape)
    if not np.all(scaled.data):
        scaled.eliminate_zeros()
    return d, scaled.tocsc()


def _solution(name: str, solver: Any, raw: Any, t0: float, n: int, with_y: bool, with_z: bool) -> Solution:
    """piqp's result in the common convention (z = the multipliers of G x ≤ h)."""
    elapsed = time.perf_counter() - t0
    status, native = _status(raw)
    ok = status is SolverStatus.OPTIMAL
    res = solver.result
    return Solution(
        backend=name,
        status=status,
        success=ok,
        x=np.array(res.x, dtype=float) if ok else None,
        z=(np.array(res.z_u, dtype=float) if with_z else np.zeros(0)) if ok else None,
        y=(np.array(res.y, dtype=float) if with_y else None) if ok else None,
        objective=float(res.info.primal_obj) if ok else float("nan"),
        solve_time=elapsed,
        info={"iterations": int(res.info.iter), "n": n, "native_status": native, "interior_point": True},
    )


def solve_lp_piqp(problem: LinearProgram, accuracy: Accuracy) -> Solution:
    """min cᵀx s.t. A_eq x = b_eq, Gx ≤ h, x ≥ 0 with piqp's sparse interior-point solver (P = 0).

    Used by the sparse defense at scale: piqp factorizes the sparse KKT system directly, where
    HiGHS's IPX and simplex are slow on the sparse-grid LP (docs/benchmarks.md).  Returns the
    interior-point answer without crossover in the convention of :mod:`rdverify.solvers.problem`.
    """
    solver = configure(piqp.SparseSolver(), accuracy)
    c = np.asarray(problem.c, dtype=float)
    n = c.shape[0]
    A_eq = sp.csc_matrix(problem.A_eq)
    G = None if problem.G is None else sp.csc_matrix(problem.G)
    h = None if problem.h is None else np.asarray(problem.h, dtype=float)
    t0 = time.perf_counter()
    solver.setup(sp.csc_matrix((n, n)), c, A_eq, np.asarray(problem.b_eq, dtype=float), G, None, h,
                 np.zeros(n), None)
    raw = solver.solve()
    return _solution("piqp-sparse-lp", solver, raw, t0, n, with_y=True, with_z=G is not None)
