"""cvxpy backend for both problems (conic solver selectable, default CLARABEL).

Building and compiling a cvxpy Problem costs several milliseconds, more than Clarabel's solve of
the property suite's small instances.  So a dense problem of modest size is solved through a
*parametrised* Problem (DPP, cvxpy's "Disciplined Parametrized Programming"): the same
formulation with cp.Parameter in place of every data array (q, G, h, A, b; c, A_eq, b_eq, G, h),
compiled once per problem shape and solver and re-solved with new parameter values, cvxpy reusing
its cached map from parameters to solver data.  The QP's constant P enters as
``quad_form(x, psd_wrap(P))`` (parameter-free, so the problem stays DPP) and is part of the key.
The compiled problems live in a bounded LRU cache (:data:`CACHE_SIZE` per thread).  Sparse or
large data (more than :data:`CACHE_MAX_PARAMETERS` parameter entries, where compiling for
parameters costs more than it saves) is solved by a Problem built for that call, as before.
Either way the solver, its settings (:func:`solver_options`) and the answer's certification
(:mod:`rdverify.solvers.certification`) are the same.
"""

from __future__ import annotations

import functools
import threading
import time
import warnings
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import cvxpy as cp
import numpy as np
import scipy.sparse as sp

from rdverify.core.errors import InvalidInput
from rdverify.core.tolerances import Accuracy
from rdverify.solvers.problem import LinearProgram, QuadraticProgram, Solution, SolverStatus, is_identity

DEFAULT_SOLVER = "CLARABEL"

CACHE_SIZE = 128
"""Parametrised problems kept per thread, least recently used evicted first (one per shape and solver)."""

CACHE_MAX_PARAMETERS = 20_000
"""Largest total size of a QP's data (entries of q, G, h, A, b) solved through a cached
parametrised problem; larger problems are built for each call (DPP compilation grows with it)."""

CACHE_MAX_LP_PARAMETERS = 9_000
"""The same for an LP (entries of c, A_eq, b_eq, G, h).  Lower than the QP's: above it a cached
LP hit is slower than a plain build (the measured crossover is in docs/benchmarks.md)."""

COMPILE_AFTER = 1
"""A shape is compiled as a parametrised problem once it has been solved this many times before:
compiling for parameters costs up to twice a plain build, so shapes seen once are built plainly."""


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


@functools.cache
def installed_solvers() -> tuple[str, ...]:
    """cvxpy's installed solvers, asked once (each call of ``cp.installed_solvers()`` tries to
    import every solver cvxpy knows)."""
    return tuple(cp.installed_solvers())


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
    if solver not in installed_solvers():
        raise InvalidInput(f"cvxpy solver '{solver}' is not installed ({', '.join(installed_solvers())})")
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
              accuracy: Accuracy, cached: bool = False) -> Solution:
    """Solve and read the answer in the common convention (z of G x ≤ h, y of the equalities)."""
    status, elapsed = _solve(prob, solver, accuracy)
    ok = status == cp.OPTIMAL
    return Solution(
        backend=f"cvxpy-{solver.lower()}",
        status=_status(status),
        success=ok,
        x=np.array(x.value, dtype=float) if ok else None,
        z=(_dual(ineq).copy() if ineq is not None else np.zeros(0)) if ok else None,
        y=_dual(eq).copy() if ok and eq is not None else None,
        objective=float(prob.value) if ok else float("nan"),
        solve_time=elapsed,
        info={"native_status": status, "interior_point": True, "parametrised": cached},
    )


# --------------------------------------------------------------- the parametrised problem cache


@dataclass
class _Compiled:
    """One parametrised problem: its variable, parameters and the constraints whose duals are read."""

    problem: cp.Problem
    x: cp.Variable
    params: dict[str, cp.Parameter]
    ineq: Any
    eq: Any
    P: np.ndarray | None = None  # the QP's constant P (compared on every hit)


_local = threading.local()


def _cache() -> OrderedDict[tuple[Any, ...], _Compiled]:
    cache = getattr(_local, "cache", None)
    if cache is None:
        cache = _local.cache = OrderedDict()
    return cache


def clear_cache() -> None:
    """Forget this thread's parametrised problems, which shapes it has seen, and its counts."""
    _cache().clear()
    _seen().clear()
    _local.hits = _local.compiled = _local.plain = 0


def cache_info() -> dict[str, int]:
    """This thread's cache: entries, and (since the thread started or :func:`clear_cache`) the
    solves through an already compiled problem (hits), the problems compiled (each solved at once),
    and the problems built for one solve (plain)."""
    return {"entries": len(_cache()), "hits": getattr(_local, "hits", 0),
            "compiled": getattr(_local, "compiled", 0), "plain": getattr(_local, "plain", 0),
            "max": CACHE_SIZE}


def _seen() -> OrderedDict[tuple[Any, ...], int]:
    seen = getattr(_local, "seen", None)
    if seen is None:
        seen = _local.seen = OrderedDict()
    return seen


def _compiled(key: tuple[Any, ...], build: Callable[[], _Compiled], P: np.ndarray | None = None
              ) -> _Compiled | None:
    """The cached problem of ``key``; else a new one from ``build()`` if the shape has been seen
    COMPILE_AFTER times before; else None (the caller builds a plain problem)."""
    cache = _cache()
    entry = cache.get(key)
    if entry is not None and (P is None or (entry.P is not None and np.array_equal(entry.P, P))):
        cache.move_to_end(key)
        _local.hits = getattr(_local, "hits", 0) + 1
        return entry
    seen = _seen()
    count = seen.pop(key, 0)
    seen[key] = count + 1
    while len(seen) > 8 * CACHE_SIZE:
        seen.popitem(last=False)
    if count < COMPILE_AFTER:
        return None
    _local.compiled = getattr(_local, "compiled", 0) + 1
    entry = cache[key] = build()
    while len(cache) > CACHE_SIZE:
        cache.popitem(last=False)
    return entry


def _dense(*arrays: Any) -> bool:
    return all(a is None or (isinstance(a, np.ndarray) and not sp.issparse(a)) for a in arrays)


def _fits(limit: int, *arrays: Any) -> bool:
    sizes = [int(np.size(a)) for a in arrays if a is not None]
    return min(sizes, default=1) > 0 and sum(sizes) <= limit


def _set(entry: _Compiled, **values: Any) -> _Compiled:
    for name, value in values.items():
        if value is not None:
            entry.params[name].value = np.asarray(value, dtype=float)
    return entry


def _p_key(P: np.ndarray) -> Any:
    """The key's part for P: "I" for an identity (the attack), else a hash of P's bytes (a hit
    compares P itself)."""
    if is_identity(P):
        return "I"
    return hash(np.ascontiguousarray(P).tobytes())


def _build_qp(n: int, m: int, p: int, P: np.ndarray) -> _Compiled:
    """solve_qp_cvxpy's formulation with q, G, h (A, b) as parameters."""
    x = cp.Variable(n)
    params = {"q": cp.Parameter(n), "G": cp.Parameter((m, n)), "h": cp.Parameter(m)}
    ineq = params["G"] @ x <= params["h"]
    eq = None
    if p:
        params["A"], params["b"] = cp.Parameter((p, n)), cp.Parameter(p)
        eq = params["A"] @ x == params["b"]
    obj = 0.5 * cp.quad_form(x, cp.psd_wrap(P)) + params["q"] @ x
    prob = cp.Problem(cp.Minimize(obj), [ineq] + ([] if eq is None else [eq]))
    return _Compiled(prob, x, params, ineq, eq, P.copy())


def _build_lp(n: int, p: int, m: int) -> _Compiled:
    """solve_lp_cvxpy's formulation with c, A_eq, b_eq (G, h) as parameters."""
    x = cp.Variable(n)
    params = {"c": cp.Parameter(n), "A_eq": cp.Parameter((p, n)), "b_eq": cp.Parameter(p)}
    eq = params["A_eq"] @ x == params["b_eq"]
    cons = [eq, x >= 0]
    ineq = None
    if m:
        params["G"], params["h"] = cp.Parameter((m, n)), cp.Parameter(m)
        ineq = params["G"] @ x <= params["h"]
        cons.append(ineq)
    return _Compiled(cp.Problem(cp.Minimize(params["c"] @ x), cons), x, params, ineq, eq)


def _qp_compiled(problem: QuadraticProgram, solver: str) -> _Compiled | None:
    P, G, A = problem.P, problem.G, problem.A
    if not _dense(P, G, A) or not _fits(CACHE_MAX_PARAMETERS, problem.q, G, problem.h, A, problem.b):
        return None
    P = np.asarray(P, dtype=float)
    n, m, p = problem.q.shape[0], G.shape[0], (0 if A is None else A.shape[0])
    entry = _compiled(("qp", solver, n, m, p, _p_key(P)), lambda: _build_qp(n, m, p, P), P)
    return None if entry is None else _set(entry, q=problem.q, G=G, h=problem.h, A=A, b=problem.b)


def _lp_compiled(problem: LinearProgram, solver: str) -> _Compiled | None:
    G = problem.G if problem.G is not None and problem.G.shape[0] > 0 else None
    h = problem.h if G is not None else None
    data = (problem.c, problem.A_eq, problem.b_eq, G, h)
    if not _dense(problem.A_eq, G) or not _fits(CACHE_MAX_LP_PARAMETERS, *data):
        return None
    n, p, m = problem.c.shape[0], problem.A_eq.shape[0], (0 if G is None else G.shape[0])
    entry = _compiled(("lp", solver, n, p, m), lambda: _build_lp(n, p, m))
    return None if entry is None else _set(entry, c=problem.c, A_eq=problem.A_eq, b_eq=problem.b_eq,
                                           G=G, h=h)


# ------------------------------------------------------------------------------ the backends


def solve_qp_cvxpy(problem: QuadraticProgram, accuracy: Accuracy, solver: str = DEFAULT_SOLVER) -> Solution:
    """min ½xᵀPx + qᵀx s.t. Ax = b, Gx ≤ h through cvxpy (default Clarabel)."""
    entry = _qp_compiled(problem, solver)
    if entry is not None:
        return _solution(solver, entry.problem, entry.x, entry.ineq, entry.eq, accuracy, cached=True)
    _local.plain = getattr(_local, "plain", 0) + 1
    x = cp.Variable(problem.q.shape[0])
    ineq = problem.G @ x <= problem.h
    eq = None if problem.A is None else problem.A @ x == problem.b
    obj = 0.5 * cp.quad_form(x, cp.psd_wrap(problem.P)) + problem.q @ x
    prob = cp.Problem(cp.Minimize(obj), [ineq] + ([] if eq is None else [eq]))
    return _solution(solver, prob, x, ineq, eq, accuracy)


def solve_lp_cvxpy(problem: LinearProgram, accuracy: Accuracy, solver: str = DEFAULT_SOLVER) -> Solution:
    """min cᵀx s.t. A_eq x = b_eq, Gx ≤ h, x ≥ 0 through cvxpy (default Clarabel)."""
    entry = _lp_compiled(problem, solver)
    if entry is not None:
        return _solution(solver, entry.problem, entry.x, entry.ineq, entry.eq, accuracy, cached=True)
    _local.plain = getattr(_local, "plain", 0) + 1
    x = cp.Variable(problem.c.shape[0])
    eq = problem.A_eq @ x == problem.b_eq
    cons = [eq, x >= 0]
    ineq = None
    if problem.G is not None and problem.G.shape[0] > 0:
        ineq = problem.G @ x <= problem.h
        cons.append(ineq)
    prob = cp.Problem(cp.Minimize(problem.c @ x), cons)
    return _solution(solver, prob, x, ineq, eq, accuracy)
