"""piqp backend for the attack QP (dense solver for small problems, sparse when it pays) and the sparse LP."""

from __future__ import annotations

import time

import numpy as np
import piqp
import scipy.sparse as sp

from rdverify.core.tolerances import Accuracy
from rdverify.solvers.problem import LinearProgram, QuadraticProgram, Solution

SPARSE_MIN_VARIABLES = 400
SPARSE_MAX_DENSITY = 0.1


def _use_sparse(problem: QuadraticProgram) -> bool:
    G = problem.G
    if sp.issparse(G):
        return True
    n = G.shape[1]
    if n < SPARSE_MIN_VARIABLES:
        return False
    return np.count_nonzero(G) / max(1, G.size) < SPARSE_MAX_DENSITY


def solve_qp_piqp(problem: QuadraticProgram, accuracy: Accuracy, sparse: bool | None = None) -> Solution:
    """min ½xᵀPx + qᵀx s.t. Gx ≤ h with piqp; z ≥ 0 are the multipliers of Gx ≤ h."""
    use_sparse = _use_sparse(problem) if sparse is None else sparse
    n = problem.q.shape[0]
    if use_sparse:
        solver = piqp.SparseSolver()
        P = sp.csc_matrix(problem.P)
        G = sp.csc_matrix(problem.G)
    else:
        solver = piqp.DenseSolver()
        P = np.asfortranarray(problem.P.toarray() if sp.issparse(problem.P) else problem.P, dtype=float)
        G = np.asfortranarray(problem.G, dtype=float)
    s = solver.settings
    s.eps_abs = accuracy.eps
    s.eps_rel = accuracy.eps
    s.eps_duality_gap_abs = accuracy.eps
    s.eps_duality_gap_rel = accuracy.eps
    s.max_iter = 500
    s.verbose = False
    t0 = time.perf_counter()
    solver.setup(P, np.asarray(problem.q, dtype=float), None, None, G, None,
                 np.asarray(problem.h, dtype=float))
    status = solver.solve()
    elapsed = time.perf_counter() - t0
    ok = status == piqp.PIQP_SOLVED
    res = solver.result
    x = np.array(res.x, dtype=float) if ok else None
    z = np.array(res.z_u, dtype=float) if ok else None
    info = res.info
    return Solution(
        backend="piqp" + ("-sparse" if use_sparse else "-dense"),
        status=str(status).split(".")[-1],
        success=bool(ok),
        x=x,
        z=z,
        objective=float(info.primal_obj) if ok else float("nan"),
        solve_time=elapsed,
        info={"iterations": int(info.iter), "n": n},
    )


def solve_lp_piqp_sparse(problem: LinearProgram, accuracy: Accuracy) -> Solution:
    """min cᵀx s.t. A_eq x = b_eq, Gx ≤ h, x ≥ 0 with piqp's sparse interior-point solver (P = 0).

    Used by the sparse defense at scale: piqp factorizes the sparse KKT system directly, where
    HiGHS's IPX (basis-preconditioned CG) and simplex are slow on the sparse-grid LP.  Returns
    the interior-point answer without crossover in the convention of
    :mod:`rdverify.solvers.problem` (reduced costs c + A_eqᵀy + Gᵀz ≥ 0); the caller verifies it.
    """
    solver = piqp.SparseSolver()
    s = solver.settings
    s.eps_abs = s.eps_rel = accuracy.eps
    s.eps_duality_gap_abs = s.eps_duality_gap_rel = accuracy.eps
    s.max_iter = 500
    s.verbose = False
    c = np.asarray(problem.c, dtype=float)
    n = c.shape[0]
    A_eq = sp.csc_matrix(problem.A_eq)
    G = None if problem.G is None else sp.csc_matrix(problem.G)
    h = None if problem.h is None else np.asarray(problem.h, dtype=float)
    t0 = time.perf_counter()
    solver.setup(sp.csc_matrix((n, n)), c, A_eq, np.asarray(problem.b_eq, dtype=float), G, None, h,
                 np.zeros(n), None)
    status = solver.solve()
    elapsed = time.perf_counter() - t0
    ok = status == piqp.PIQP_SOLVED
    res = solver.result
    info = res.info
    return Solution(
        backend="piqp-sparse-lp",
        status=str(status).split(".")[-1],
        success=bool(ok),
        x=np.array(res.x, dtype=float) if ok else None,
        z=(np.array(res.z_u, dtype=float) if G is not None else np.zeros(0)) if ok else None,
        y=np.array(res.y, dtype=float) if ok else None,
        objective=float(info.primal_obj) if ok else float("nan"),
        solve_time=elapsed,
        info={"iterations": int(info.iter), "n": n},
    )
