"""scipy backend for the defense LP: ``scipy.optimize.linprog`` with HiGHS."""

from __future__ import annotations

import time

import numpy as np
from scipy.optimize import linprog

from rdverify.core.tolerances import Accuracy
from rdverify.solvers.problem import LinearProgram, Solution, SolverStatus

_STATUS = {0: SolverStatus.OPTIMAL, 1: SolverStatus.MAX_ITERATIONS, 2: SolverStatus.INFEASIBLE,
           3: SolverStatus.UNBOUNDED, 4: SolverStatus.NUMERICAL_ERROR}


def solve_lp_highs(problem: LinearProgram, accuracy: Accuracy, method: str = "highs") -> Solution:
    """min cᵀx s.t. A_eq x = b_eq, Gx ≤ h, x ≥ 0.  HiGHS marginals are ∂obj/∂b, so y = −marginals."""
    has_ineq = problem.G is not None and problem.G.shape[0] > 0
    t0 = time.perf_counter()
    res = linprog(
        problem.c,
        A_ub=problem.G if has_ineq else None,
        b_ub=problem.h if has_ineq else None,
        A_eq=problem.A_eq,
        b_eq=problem.b_eq,
        bounds=(0, None),
        method=method,
        options={
            "primal_feasibility_tolerance": max(accuracy.eps, 1e-10),
            "dual_feasibility_tolerance": max(accuracy.eps, 1e-10),
        },
    )
    elapsed = time.perf_counter() - t0
    ok = res.status == 0
    y = -np.asarray(res.eqlin.marginals, dtype=float) if ok else None
    z = (
        -np.asarray(res.ineqlin.marginals, dtype=float)
        if ok and has_ineq
        else (np.zeros(0) if ok else None)
    )
    return Solution(
        backend="scipy",
        status=_STATUS.get(int(res.status), SolverStatus.UNKNOWN),
        success=bool(ok),
        x=np.asarray(res.x, dtype=float) if ok else None,
        z=z,
        y=y,
        objective=float(res.fun) if ok else float("nan"),
        solve_time=elapsed,
        info={"iterations": int(getattr(res, "nit", 0)), "native_status": f"{res.status}: {res.message}"},
    )
