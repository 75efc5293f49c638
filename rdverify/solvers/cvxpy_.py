"""cvxpy backend for both problems (conic solver selectable, default CLARABEL)."""

from __future__ import annotations

import time
import warnings

import cvxpy as cp
import numpy as np

from rdverify.core.errors import InvalidInput
from rdverify.core.tolerances import Accuracy
from rdverify.solvers.problem import LinearProgram, QuadraticProgram, Solution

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


def solve_qp_cvxpy(problem: QuadraticProgram, accuracy: Accuracy, solver: str = DEFAULT_SOLVER) -> Solution:
    n = problem.q.shape[0]
    x = cp.Variable(n)
    ineq = problem.G @ x <= problem.h
    obj = 0.5 * cp.quad_form(x, cp.psd_wrap(problem.P)) + problem.q @ x
    prob = cp.Problem(cp.Minimize(obj), [ineq])
    status, elapsed = _solve(prob, solver, accuracy)
    ok = status == cp.OPTIMAL
    return Solution(
        backend=f"cvxpy-{solver.lower()}",
        status=status,
        success=ok,
        x=np.asarray(x.value, dtype=float) if ok else None,
        z=np.asarray(ineq.dual_value, dtype=float).ravel() if ok else None,
        objective=float(prob.value) if ok else float("nan"),
        solve_time=elapsed,
    )


def solve_lp_cvxpy(problem: LinearProgram, accuracy: Accuracy, solver: str = DEFAULT_SOLVER) -> Solution:
    n = problem.c.shape[0]
    x = cp.Variable(n)
    eq = problem.A_eq @ x == problem.b_eq
    cons = [eq, x >= 0]
    ineq = None
    if problem.G is not None and problem.G.shape[0] > 0:
        ineq = problem.G @ x <= problem.h
        cons.append(ineq)
    prob = cp.Problem(cp.Minimize(problem.c @ x), cons)
    status, elapsed = _solve(prob, solver, accuracy)
    ok = status == cp.OPTIMAL
    return Solution(
        backend=f"cvxpy-{solver.lower()}",
        status=status,
        success=ok,
        x=np.asarray(x.value, dtype=float) if ok else None,
        z=(np.asarray(ineq.dual_value, dtype=float).ravel() if ineq is not None else np.zeros(0))
        if ok
        else None,
        y=np.asarray(eq.dual_value, dtype=float).ravel() if ok else None,
        objective=float(prob.value) if ok else float("nan"),
        solve_time=elapsed,
    )
