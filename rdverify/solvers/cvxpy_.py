"""cvxpy backend for both problems (conic solver selectable, default CLARABEL)."""

from __future__ import annotations

import time
import warnings
from typing import Any

import cvxpy as cp
import numpy as np

from rdverify.core.errors import InvalidInput
from rdverify.core.tolerances import Accuracy
from rdverify.solvers.problem import LinearProgram, QuadraticProgram, Solution, SolverStatus

DEFAULT_SOLVER = "CLARABEL"


def solver_options(solver: str, accuracy: Accuracy) -> dict:
    """Map one accuracy to each conic solver's own settings."""
    eps = accuracy.eps
    if solver == "CLARABEL":
        return {"tol_gap_abs": eps, "tol_gap_rel": eps, "tol_feas": eps, "max_iter": 500}
    if solver == "OSQP":
        return {"eps_abs": eps, "eps_rel": eps, "max_iter": 200_000, "polish": True}
    if solver == "SCS":
        return {"eps_abs": eps, "eps_rel": eps, "max_iters": 200_000}
    if solver == "ECOS":
        return {"abstol": eps, "reltol": eps, "feastol": eps}
    return {}


def _status(status: str) -> SolverStatus:
    if status == cp.OPTIMAL:
        return SolverStatus.OPTIMAL
    if status in (cp.INFEASIBLE, cp.INFEASIBLE_INACCURATE):
        return SolverStatus.INFEASIBLE
    if status in (cp.UNBOUNDED, cp.UNBOUNDED_INACCURATE):
        return SolverStatus.UNBOUNDED
    if status == cp.USER_LIMIT:
        return SolverStatus.MAX_ITERATIONS
    if status.startswith("solver error") or status == cp.OPTIMAL_INACCURATE:
        return SolverStatus.NUMERICAL_ERROR
    return SolverStatus.UNKNOWN


def _solve(prob: cp.Problem, solver: str, accuracy: Accuracy) -> tuple[str, float]:
    if solver not in cp.installed_solvers():
        raise InvalidInput(f"cvxpy solver '{solver}' is not installed ({', '.join(cp.installed_solvers())})")
    t0 = time.perf_counter()
    try:
        # cvxpy warns ("Solution may be inaccurate …") on inaccurate or limited solves; the status
        # says the same and is turned into a SolverError, so the warning would only put a second,
        # multi-line message on the CLI's stderr.
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)
            prob.solve(solver=solver, **solver_options(solver, accuracy))
    except cp.error.SolverError as exc:
        return f"solver error: {exc}", time.perf_counter() - t0
    return str(prob.status), time.perf_counter() - t0


def _dual(constraint: Any) -> np.ndarray:
    return np.asarray(constraint.dual_value, dtype=float).ravel()


def _solution(solver: str, prob: cp.Problem, x: cp.Variable, ineq: Any, eq: Any,
              accuracy: Accuracy) -> Solution:
    """Solve and read the answer in the common convention (z of G x ≤ h, y of the equalities)."""
    status, elapsed = _solve(prob, solver, accuracy)
    ok = status == cp.OPTIMAL
    return Solution(
        backend=f"cvxpy-{solver.lower()}",
        status=_status(status),
        success=ok,
        x=np.asarray(x.value, dtype=float) if ok else None,
        z=(_dual(ineq) if ineq is not None else np.zeros(0)) if ok else None,
        y=_dual(eq) if ok and eq is not None else None,
        objective=float(prob.value) if ok else float("nan"),
        solve_time=elapsed,
        info={"native_status": status, "interior_point": True},
    )


def solve_qp_cvxpy(problem: QuadraticProgram, accuracy: Accuracy, solver: str = DEFAULT_SOLVER) -> Solution:
    """min ½xᵀPx + qᵀx s.t. Ax = b, Gx ≤ h through cvxpy (default Clarabel)."""
    x = cp.Variable(problem.q.shape[0])
    ineq = problem.G @ x <= problem.h
    eq = None if problem.A is None else problem.A @ x == problem.b
    obj = 0.5 * cp.quad_form(x, cp.psd_wrap(problem.P)) + problem.q @ x
    prob = cp.Problem(cp.Minimize(obj), [ineq] + ([] if eq is None else [eq]))
    return _solution(solver, prob, x, ineq, eq, accuracy)


def solve_lp_cvxpy(problem: LinearProgram, accuracy: Accuracy, solver: str = DEFAULT_SOLVER) -> Solution:
    """min cᵀx s.t. A_eq x = b_eq, Gx ≤ h, x ≥ 0 through cvxpy (default Clarabel)."""
    x = cp.Variable(problem.c.shape[0])
    eq = problem.A_eq @ x == problem.b_eq
    cons = [eq, x >= 0]
    ineq = None
    if problem.G is not None and problem.G.shape[0] > 0:
        ineq = problem.G @ x <= problem.h
        cons.append(ineq)
    prob = cp.Problem(cp.Minimize(problem.c @ x), cons)
    return _solution(solver, prob, x, ineq, eq, accuracy)
