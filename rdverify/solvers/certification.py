"""Verification of every solver answer: feasibility and KKT residuals (Lemma 7 for the attack QP).

A backend's claim of optimality is never trusted on its own: the residuals are
recomputed here from the problem data, and anything beyond the tolerance of
:mod:`rdverify.core.tolerances` raises :class:`SolverError`.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from rdverify.core.errors import SolverError
from rdverify.core.tolerances import Accuracy
from rdverify.solvers.problem import LinearProgram, QuadraticProgram, Solution


def _mul(M, x: np.ndarray) -> np.ndarray:
    return np.asarray(M @ x).ravel()


def _tmul(M, z: np.ndarray) -> np.ndarray:
    return np.asarray(M.T @ z).ravel()


def _require(solution: Solution) -> None:
    if not solution.success or solution.x is None:
        raise SolverError(solution.backend, solution.status, "no optimal solution")
    if not np.all(np.isfinite(solution.x)):
        raise SolverError(solution.backend, solution.status, "non-finite primal values")


def _fail_if_over(solution: Solution, residuals: dict[str, float], tol: float) -> Solution:
    worst = max(residuals, key=lambda k: residuals[k]) if residuals else None
    if worst is not None and not residuals[worst] <= tol:
        raise SolverError(
            solution.backend,
            solution.status,
            f"not verified: {worst} residual {residuals[worst]:.3g} > tolerance {tol:.3g}",
        )
    return dataclasses.replace(solution, residuals=residuals)


def qp_residuals(problem: QuadraticProgram, x: np.ndarray, z: np.ndarray) -> dict[str, float]:
    """Stationarity, primal feasibility, dual feasibility and complementary slackness."""
    slack = _mul(problem.G, x) - problem.h
    stat = _mul(problem.P, x) + problem.q + _tmul(problem.G, z)
    zscale = 1.0 + float(np.max(np.abs(z), initial=0.0))
    return {
        "stationarity": float(np.max(np.abs(stat), initial=0.0)),
        "primal": float(np.max(slack, initial=0.0)),
        "dual": float(max(0.0, -float(np.min(z, initial=0.0)))),
        "complementarity": float(np.max(np.abs(z * slack), initial=0.0)) / zscale,
    }


def verify_qp(problem: QuadraticProgram, solution: Solution, accuracy: Accuracy) -> Solution:
    _require(solution)
    if solution.z is None or not np.all(np.isfinite(solution.z)):
        raise SolverError(solution.backend, solution.status, "no dual multipliers")
    res = qp_residuals(problem, solution.x, solution.z)
    return _fail_if_over(solution, res, accuracy.verify(problem.scale))


POLISH_THRESHOLDS = (1e-9, 1e-7, 1e-5, 1e-3)
"""Slack thresholds (relative to the problem's scale) tried, in order, to guess the active set."""


def _dense(M) -> np.ndarray:
    import scipy.sparse as sp

    return M.toarray() if sp.issparse(M) else np.asarray(M, dtype=float)


def polish_qp(problem: QuadraticProgram, solution: Solution, accuracy: Accuracy) -> Solution:
    """Refine a verified interior-point answer to the exact KKT point of its active set.

    Small KKT residuals do not make x accurate when the QP is degenerate (constraints
    with slack 0 *and* multiplier 0 at the optimum, common in the attack when R̄ has
    ties): an interior-point iterate keeps both of order √gap there, so x can be
    √(1e-9)-ish off while every residual is below 1e-9 (the two attack backends then
    disagree on R̂ by 1e-5).  Polishing: take the constraints with slack within a
    threshold as active, solve the equality-constrained QP (one least-squares KKT solve;
    consistent even when the active rows are dependent), recover multipliers z ≥ 0 by
    non-negative least squares, and accept the result only if it satisfies the full KKT
    conditions to the solver accuracy itself (so a wrong guess is never accepted: a
    KKT point of a convex QP is optimal).  Otherwise the solver's answer is kept.
    """
    from scipy.optimize import nnls

    assert solution.x is not None and solution.z is not None
    G = _dense(problem.G)
    P = _dense(problem.P)
    q = np.asarray(problem.q, dtype=float)
    h = np.asarray(problem.h, dtype=float)
    n, scale = q.shape[0], max(1.0, problem.scale)
    identity = P.shape == (n, n) and bool(np.array_equal(P, np.eye(n)))
    slack = G @ solution.x - h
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
        if identity:  # the attack: x is the projection of −q onto {G_A x = h_A} (min-norm step)
            x = -q - np.linalg.lstsq(GA, GA @ (-q) - h[active], rcond=None)[0] if m else -q
        else:
            kkt = np.block([[P, GA.T], [GA, np.zeros((m, m))]])
            x = np.linalg.lstsq(kkt, np.concatenate([-q, h[active]]), rcond=None)[0][:n]
        z = np.zeros(G.shape[0])
        if m:
            z[active] = nnls(GA.T, -(P @ x + q))[0]
        res = qp_residuals(problem, x, z)
        if all(v <= strict for v in res.values()):
            return dataclasses.replace(
                solution, x=x, z=z, residuals=res, info={**solution.info, "polished": True}
            )
    return solution


def lp_residuals(problem: LinearProgram, solution: Solution) -> dict[str, float]:
    x, y = solution.x, solution.y
    z = solution.z if solution.z is not None else np.zeros(0)
    c = problem.c
    eq = _mul(problem.A_eq, x) - problem.b_eq
    reduced = c + _tmul(problem.A_eq, y)
    ineq = np.zeros(0)
    if problem.G is not None and len(z):
        reduced = reduced + _tmul(problem.G, z)
        ineq = _mul(problem.G, x) - problem.h
    primal_obj = float(c @ x)
    dual_obj = -float(problem.b_eq @ y) - (float(problem.h @ z) if len(z) else 0.0)
    return {
        "equality": float(np.max(np.abs(eq), initial=0.0)),
        "inequality": float(np.max(ineq, initial=0.0)),
        "bounds": float(max(0.0, -float(np.min(x, initial=0.0)))),
        "dual": float(max(0.0, -float(np.min(z, initial=0.0)))),
        "reduced_cost": float(max(0.0, -float(np.min(reduced, initial=0.0)))),
        "gap": abs(primal_obj - dual_obj) / (1.0 + abs(primal_obj)),
    }


def verify_lp(problem: LinearProgram, solution: Solution, accuracy: Accuracy) -> Solution:
    _require(solution)
    if solution.y is None or not np.all(np.isfinite(solution.y)):
        raise SolverError(solution.backend, solution.status, "no dual multipliers")
    res = lp_residuals(problem, solution)
    return _fail_if_over(solution, res, accuracy.verify(problem.scale))
