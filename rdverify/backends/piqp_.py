"""piqp backend for the attack QP (dense solver for small problems, sparse when it pays)."""

from __future__ import annotations

import time

import numpy as np
import piqp
import scipy.sparse as sp

from rdverify.backends.problem import QuadraticProgram, Solution
from rdverify.tolerances import Accuracy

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
