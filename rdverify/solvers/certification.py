"""Certification of every solver answer: residuals, verification, polishing (Lemma 7 for the attack QP).

A backend's claim of optimality is never trusted on its own: the residuals are recomputed here
from the problem data (one residual function per problem type), and anything beyond the
tolerance of :mod:`rdverify.core.tolerances` raises :class:`SolverError`.  A verified
interior-point answer to a QP is then polished to the exact KKT point of its active set
(:func:`polish_qp`, one loop over :data:`POLISH_THRESHOLDS` with a dense or a sparse KKT solve).
"""

from __future__ import annotations

import dataclasses
import weakref
from collections.abc import Callable
from typing import Any

import numpy as np
import scipy.sparse as sp

from rdverify.core.errors import SolverError
from rdverify.core.tolerances import Accuracy
from rdverify.solvers.problem import (
    LinearProgram,
    QuadraticProgram,
    Solution,
    is_identity,
    is_shared_identity,
    replaced,
)

_maximum, _minimum = np.maximum.reduce, np.minimum.reduce
"""The ufuncs' own reductions: what ``ndarray.max``/``min`` call, without their Python-level
wrapper (about 1 µs a call on the benchmark machine; a verified answer makes dozens)."""


def amax(v: np.ndarray) -> float:
    """max|v|, 0 for an empty array: ``np.max(np.abs(v), initial=0.0)`` without numpy's Python-level
    reduction wrapper (a few µs a call, many calls per verified answer); NaN gives NaN."""
    return float(_maximum(np.abs(v), axis=None)) if v.size else 0.0


def max0(v: np.ndarray) -> float:
    """max(0, max v): ``np.max(v, initial=0.0)`` without the wrapper; NaN gives NaN."""
    return max(float(_maximum(v, axis=None)), 0.0) if v.size else 0.0


def min0(v: np.ndarray) -> float:
    """min(0, min v): ``np.min(v, initial=0.0)`` without the wrapper; NaN gives NaN."""
    return min(float(_minimum(v, axis=None)), 0.0) if v.size else 0.0


def _mul(M: Any, x: np.ndarray) -> np.ndarray:
    """M x as a flat array (a dense M times a vector is one already; a sparse M's product may be
    a matrix)."""
    return M @ x if type(M) is np.ndarray and x.ndim == 1 else np.asarray(M @ x).ravel()


def _tmul(M: Any, z: np.ndarray) -> np.ndarray:
    """Mᵀ z as a flat array (as :func:`_mul`)."""
    return M.T @ z if type(M) is np.ndarray and z.ndim == 1 else np.asarray(M.T @ z).ravel()


def _require(solution: Solution) -> None:
    if not solution.success or solution.x is None:
        native = solution.info.get("native_status")
        detail = f"{native}: no optimal solution" if native and native != solution.status else (
            "no optimal solution")
        raise SolverError(solution.backend, str(solution.status), detail)
    if not np.logical_and.reduce(np.isfinite(solution.x), axis=None):
        raise SolverError(solution.backend, str(solution.status), "non-finite primal values")


def check_residuals(backend: str, status: str, residuals: dict[str, float], tol: float) -> None:
    """Raise :class:`SolverError` naming the worst residual if any exceeds ``tol`` or is NaN.

    A NaN residual is the worst (``max`` alone would pass over one that is not the first key:
    every comparison with NaN is false)."""
    if not residuals:
        return
    worst = next((k for k, v in residuals.items() if v != v), None)  # a NaN, if there is one
    if worst is None:
        worst = max(residuals, key=lambda k: residuals[k])
    if not residuals[worst] <= tol:
        raise SolverError(
            backend, status, f"not verified: {worst} residual {residuals[worst]:.3g} > tolerance {tol:.3g}"
        )


def verified_stacked(backend: str, residuals: dict[str, np.ndarray], finite: np.ndarray,
                     tolerances: np.ndarray) -> list[dict[str, float] | None]:
    """The certification of :func:`verify_qp` / :func:`verify_lp` for each answer of a batch:
    problem b's residuals (``residuals[name][b]``, from :func:`projection_residuals_stacked` or
    :func:`flow_lp_residuals_stacked`) as floats if its answer is finite (``finite[b]``: x, the
    multipliers) and :func:`check_residuals` accepts them at ``tolerances[b]``, else None (the
    caller then solves that problem alone, through :func:`~rdverify.solvers.solve_qp` /
    :func:`~rdverify.solvers.solve_lp`)."""
    ok = certified_stacked(backend, residuals, finite, tolerances)
    return [residuals_of(residuals, b) if ok[b] else None for b in range(len(finite))]


def residuals_of(residuals: dict[str, np.ndarray], b: int) -> dict[str, float]:
    """Problem b's residuals of a batch as floats (the ``residuals`` of its single answer)."""
    return {name: float(value[b]) for name, value in residuals.items()}


def certified_stacked(backend: str, residuals: dict[str, np.ndarray], finite: np.ndarray,
                      tolerances: np.ndarray) -> np.ndarray:
    """:func:`verified_stacked`'s decision alone, (B,) bool: answer b is certified iff it is
    finite and :func:`check_residuals` accepts its residuals at ``tolerances[b]``.

    Every residual ≤ its tolerance is decided for all answers at once (there
    :func:`check_residuals` accepts: its worst residual is ≤ the tolerance); a finite answer
    that comparison rejects is given to :func:`check_residuals` itself, so that the decision is
    its own in every case."""
    finite = np.asarray(finite, dtype=bool)
    if not residuals:
        return finite.copy()
    values = np.stack([np.asarray(v, dtype=float) for v in residuals.values()])  # (names, B)
    ok = finite & np.all(values <= np.asarray(tolerances, dtype=float)[None, :], axis=0)
    for b in np.flatnonzero(finite & ~ok):
        try:
            check_residuals(backend, "optimal", residuals_of(residuals, int(b)), float(tolerances[b]))
        except SolverError:
            continue  # not certified: the caller solves it alone
        ok[b] = True
    return ok


def qp_residuals(
    problem: QuadraticProgram, x: np.ndarray, z: np.ndarray, y: np.ndarray | None = None
) -> dict[str, float]:
    """Stationarity, primal (equality and inequality) and dual feasibility, complementarity, gap."""
    slack = _mul(problem.G, x) - problem.h
    Px = x if is_shared_identity(problem.P) else _mul(problem.P, x)  # I x = x, the same numbers
    stat = Px + problem.q + _tmul(problem.G, z)
    res: dict[str, float] = {}
    xPx = float(x @ Px)
    dual_obj = -0.5 * xPx - float(problem.h @ z)
    if problem.A is not None:
        assert problem.b is not None
        yy = np.zeros(problem.n_eq) if y is None else y
        stat = stat + _tmul(problem.A, yy)
        res["equality"] = amax(_mul(problem.A, x) - problem.b)
        dual_obj -= float(problem.b @ yy)
    primal_obj = 0.5 * xPx + float(problem.q @ x)
    for name, value in qp_residual_terms(stat, slack, z, primal_obj, dual_obj).items():
        res[name] = float(value)
    return res


def _amax_last(v: np.ndarray) -> Any:
    """max|v| along the last axis (0 for none)."""
    return _maximum(np.abs(v), axis=-1, initial=0.0)


def _dual_sign(v: np.ndarray) -> Any:
    """max(0, −min(0, min v)) along the last axis (NaN gives 0, as Python's max(0.0, nan))."""
    return np.fmax(0.0, -_minimum(v, axis=-1, initial=0.0))


def qp_residual_terms(stat: np.ndarray, slack: np.ndarray, z: np.ndarray, primal_obj: Any,
                      dual_obj: Any) -> dict[str, Any]:
    """The QP residuals from the KKT quantities: stationarity Px + q + Gᵀz (+ Aᵀy), primal slack
    Gx − h, multipliers z, the primal and dual objectives.  The one definition of each residual
    of :func:`qp_residuals`, reduced along the last axis: for one problem (1-D arrays, floats)
    or a batch with a leading axis (:func:`projection_residuals_stacked`)."""
    return {
        "stationarity": _amax_last(stat),
        "primal": _maximum(slack, axis=-1, initial=0.0),
        "dual": _dual_sign(z),
        "complementarity": _amax_last(z * slack) / (1.0 + _amax_last(z)),
        "gap": abs(primal_obj - dual_obj) / (1.0 + abs(primal_obj)),  # floats or arrays
    }


def projection_residuals_stacked(x: np.ndarray, q: np.ndarray, G: np.ndarray, h: np.ndarray,
                                 z: np.ndarray) -> dict[str, np.ndarray]:
    """:func:`qp_residuals` of B problems with P = I and no equalities (the attack) at once:
    x, q (B, n), G (B, K, n), h, z (B, K); each entry (B,) is that residual of each problem, by
    :func:`qp_residual_terms` (P x is x exactly for P = I).  Zero padding (zero columns of G
    with zero x and q, zero rows with h = 0 and z = 0) changes none of them."""
    slack = (G @ x[:, :, None])[:, :, 0] - h
    stat = x + q + (np.swapaxes(G, 1, 2) @ z[:, :, None])[:, :, 0]
    xPx = np.einsum("bi,bi->b", x, x)
    dual_obj = -0.5 * xPx - np.einsum("bk,bk->b", h, z)
    primal_obj = 0.5 * xPx + np.einsum("bi,bi->b", q, x)
    return qp_residual_terms(stat, slack, z, primal_obj, dual_obj)


def verify_qp(problem: QuadraticProgram, solution: Solution, accuracy: Accuracy) -> Solution:
    """The solution with its residuals, or :class:`SolverError` if not optimal to the tolerance."""
    _require(solution)
    assert solution.x is not None
    if solution.z is None or not np.logical_and.reduce(np.isfinite(solution.z), axis=None):
        raise SolverError(solution.backend, str(solution.status), "no dual multipliers")
    if problem.A is not None and (solution.y is None or not np.isfinite(solution.y).all()):
        raise SolverError(solution.backend, str(solution.status), "no equality multipliers")
    res = qp_residuals(problem, solution.x, solution.z, solution.y)
    check_residuals(solution.backend, str(solution.status), res, accuracy.verify(problem.scale))
    return replaced(solution, residuals=res)


POLISH_THRESHOLDS = (1e-9, 1e-7, 1e-5, 1e-4, 1e-3)
"""Slack thresholds (relative to the problem's scale) tried, in order, to guess the active set.

The largest ones matter on badly scaled problems: a hunt found an 18-state sparse attack whose
interior-point answer had active slacks up to 7e-3 at scale 317 (``reports/regressions/``)."""

KKTSolve = Callable[[QuadraticProgram, np.ndarray], "tuple[np.ndarray, np.ndarray, np.ndarray] | None"]
"""(problem, active rows) -> (x, y, z on the active rows), or None if the KKT system is singular."""


def _dense(M: Any) -> np.ndarray:
    return M.toarray() if sp.issparse(M) else np.asarray(M, dtype=float)


def dense_kkt(problem: QuadraticProgram, active: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The equality-constrained QP on ``active`` by least squares (consistent for dependent rows).

    Multipliers z ≥ 0 on the active rows by non-negative least squares.  For P = I and no
    equalities (the attack) x is the projection of −q onto {G_A x = h_A} (min-norm step).
    """
    from scipy.optimize import nnls

    G, P = _dense(problem.G), _dense(problem.P)
    q, h = np.asarray(problem.q, dtype=float), np.asarray(problem.h, dtype=float)
    n = q.shape[0]
    E = np.zeros((0, n)) if problem.A is None else _dense(problem.A)
    e = np.zeros(0) if problem.b is None else np.asarray(problem.b, dtype=float)
    C = np.vstack([E, G[active]])
    d = np.concatenate([e, h[active]])
    m, n_eq = C.shape[0], E.shape[0]
    if n_eq == 0 and is_identity(P):
        x = -q - np.linalg.lstsq(C, C @ (-q) - d, rcond=None)[0] if m else -q
    else:
        kkt = np.block([[P, C.T], [C, np.zeros((m, m))]])
        sol = np.linalg.lstsq(kkt, np.concatenate([-q, d]), rcond=None)[0]
        x = sol[:n]
        if n_eq:  # multipliers straight from the KKT solve (the acceptance check decides)
            return x, sol[n:n + n_eq], np.maximum(sol[n + n_eq:], 0.0)
    zA = nnls(G[active].T, -(P @ x + q))[0] if len(active) else np.zeros(0)
    return x, np.zeros(0), zA


def sparse_kkt(problem: QuadraticProgram,
               active: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """The equality-constrained QP on ``active`` by one sparse LU of its KKT system (None if singular)."""
    from scipy.sparse.linalg import splu

    n = problem.q.shape[0]
    A = sp.csr_matrix((0, n)) if problem.A is None else sp.csr_matrix(problem.A)
    b = np.zeros(0) if problem.b is None else np.asarray(problem.b, dtype=float)
    GA = sp.csr_matrix(problem.G)[active]
    n_eq, m = A.shape[0], len(active)
    kkt = sp.bmat([[sp.csc_matrix(problem.P), A.T, GA.T], [A, None, None], [GA, None, None]], format="csc")
    kkt = kkt + sp.diags(np.zeros(n + n_eq + m), format="csc")  # explicit diagonal for splu
    rhs = np.concatenate([-np.asarray(problem.q, dtype=float), b, np.asarray(problem.h)[active]])
    try:
        sol = splu(kkt).solve(rhs)
    except RuntimeError:  # singular: dependent active rows
        return None
    if not np.all(np.isfinite(sol)):
        return None
    return sol[:n], sol[n:n + n_eq], np.maximum(sol[n + n_eq:], 0.0)


def polish_qp(problem: QuadraticProgram, solution: Solution, accuracy: Accuracy,
              kkt_solve: KKTSolve | None = None) -> Solution:
    """Refine a verified interior-point answer to the exact KKT point of its active set.

    Small KKT residuals do not make x accurate when the QP is degenerate (constraints with
    slack 0 *and* multiplier 0 at the optimum, common in the attack when R̄ has ties): an
    interior-point iterate keeps both of order √gap there, so x can be √(1e-9)-ish off while
    every residual is below 1e-9 (the two attack backends then disagree on R̂ by 1e-5).
    Polishing: take the constraints with slack within a threshold as active, solve the
    equality-constrained QP (``kkt_solve``: :func:`dense_kkt` for dense data, :func:`sparse_kkt`
    for sparse), and accept the result only if it satisfies the full KKT conditions to the
    solver accuracy itself (a KKT point of a convex QP is its optimum, so a wrong guess is
    never accepted).  Otherwise the solver's answer is kept.
    """
    assert solution.x is not None and solution.z is not None
    solve = kkt_solve or (sparse_kkt if sp.issparse(problem.G) else dense_kkt)
    slack = _mul(problem.G, solution.x) - problem.h
    strict = accuracy.eps * max(1.0, problem.scale)
    # thresholds relative to the answer's own magnitude too: a badly scaled attack (small μ(s),
    # R̂ of order ε/μ(s) ≫ R̄) leaves interior-point slacks far above eps·scale; the acceptance
    # test below (the full KKT conditions at eps·scale) is unchanged
    reach = max(1.0, problem.scale, amax(solution.x))
    tried: set[tuple[int, ...]] = set()
    for threshold in POLISH_THRESHOLDS:
        active = np.flatnonzero(slack >= -threshold * reach)
        key = tuple(int(k) for k in active)
        if key in tried:
            continue
        tried.add(key)
        out = solve(problem, active)
        if out is None:
            continue
        x, y, zA = out
        z = np.zeros(problem.G.shape[0])
        z[active] = zA
        res = qp_residuals(problem, x, z, y if problem.A is not None else None)
        if all(v <= strict for v in res.values()):
            return dataclasses.replace(solution, x=x, z=z, y=y if problem.A is not None else solution.y,
                                       residuals=res, info={**solution.info, "polished": True})
    return solution


def _immutable(a: Any) -> bool:
    """Whether ``a`` is a numpy array that cannot change: it and every array it is a view of
    are read-only (a read-only view of a writable array can still change through its base)."""
    while isinstance(a, np.ndarray):
        if a.flags.writeable:
            return False
        a = a.base
    return a is None or isinstance(a, bytes)


_KEPT_LP: list[tuple[tuple[weakref.ref[Any] | None, ...], dict[str, float]] | None] = [None]
"""The last :func:`lp_residuals` result with weak references to what it was computed from."""


def _lp_inputs(problem: LinearProgram, solution: Solution) -> tuple[Any, ...] | None:
    """What :func:`lp_residuals` reads, if none of it can change (the LP's dense arrays and the
    solution's x, y, z all :func:`_immutable`), else None."""
    p = problem
    arrays = (p.c, p.A_eq, p.b_eq, p.G, p.h, solution.x, solution.y, solution.z)
    if not all(a is None or _immutable(a) for a in arrays):
        return None
    return (p, *arrays)


def lp_residuals(problem: LinearProgram, solution: Solution) -> dict[str, float]:
    """Equality, inequality and bound feasibility, dual feasibility, reduced costs, duality gap.

    The last result is kept when the LP's arrays and the solution's x, y and z are read-only
    (they cannot change), and returned again, as a new dict, when it is asked for with the very
    same objects: a backend that pre-checks its answer by this function (``tight-basis``) and
    :func:`verify_lp` after it then compute the residuals once.  Nothing the backend says enters:
    the kept numbers are this function's own, from the same data."""
    inputs = _lp_inputs(problem, solution)
    kept = _KEPT_LP[0]
    if inputs is not None and kept is not None and len(kept[0]) == len(inputs) and all(
            (ref is None and obj is None) or (ref is not None and ref() is obj)
            for ref, obj in zip(kept[0], inputs, strict=True)):
        return dict(kept[1])
    res = _lp_residuals(problem, solution)
    if inputs is not None:
        _KEPT_LP[0] = (tuple(None if obj is None else weakref.ref(obj) for obj in inputs), dict(res))
    return res


def _lp_residuals(problem: LinearProgram, solution: Solution) -> dict[str, float]:
    x, y = solution.x, solution.y
    assert x is not None and y is not None
    z = solution.z if solution.z is not None else np.zeros(0)
    c = problem.c
    eq = _mul(problem.A_eq, x) - problem.b_eq
    reduced = c + _tmul(problem.A_eq, y)
    ineq = np.zeros(0)
    if problem.G is not None and len(z):
        assert problem.h is not None
        reduced = reduced + _tmul(problem.G, z)
        ineq = _mul(problem.G, x) - problem.h
    primal_obj = float(c @ x)
    dual_obj = -float(problem.b_eq @ y) - (float(problem.h @ z) if len(z) and problem.h is not None else 0.0)
    terms = lp_residual_terms(eq, ineq, x, z, reduced, primal_obj, dual_obj)
    return {name: float(value) for name, value in terms.items()}


def lp_residual_terms(eq: np.ndarray, ineq: np.ndarray, x: np.ndarray, z: np.ndarray, reduced: np.ndarray,
                      primal_obj: Any, dual_obj: Any) -> dict[str, Any]:
    """The LP residuals from A_eq x − b_eq, G x − h, x, z, the reduced costs c + A_eqᵀy + Gᵀz and
    the two objectives: the one definition of each residual of :func:`lp_residuals`, reduced
    along the last axis, for one LP or a batch (:func:`flow_lp_residuals_stacked`)."""
    return {
        "equality": _amax_last(eq),
        "inequality": _maximum(ineq, axis=-1, initial=0.0),
        "bounds": _dual_sign(x),
        "dual": _dual_sign(z),
        "reduced_cost": _dual_sign(reduced),
        "gap": abs(primal_obj - dual_obj) / (1.0 + abs(primal_obj)),  # floats or arrays
    }


def flow_lp_residuals_stacked(P: np.ndarray, gamma: np.ndarray, b_eq: np.ndarray, c: np.ndarray,
                              G: np.ndarray, rows: np.ndarray, x: np.ndarray, y: np.ndarray,
                              z: np.ndarray, columns: np.ndarray) -> dict[str, np.ndarray]:
    """:func:`lp_residuals` of B LPs at once whose equalities are Bellman flow constraints, as
    the defense's (A_eq ψ = Σ_a ψ(·, a) − γ Σ_{s,a} P(s, a, ·) ψ(s, a) = b_eq,
    :func:`~rdverify.core.occupancy.flow_matrix`) and whose inequality rows are the ``rows``
    (B, K) of G (B, K, n) with h = 0, by :func:`lp_residual_terms`.

    ``P`` (B, S, A, S), ``gamma`` (B,), ``b_eq`` (B, S), ``c``, ``x`` (B, n = S·A), ``y`` (B, S),
    ``z`` (B, K); ``columns`` (B, n) marks each LP's own columns.  Padding (states or columns not
    an LP's own, with zero data and zero x, y; rows not in ``rows``) enters none of the residuals.
    """
    B, S, A, _ = P.shape
    P2 = P.reshape(B, S * A, S)
    eq = x.reshape(B, S, A).sum(axis=2) - gamma[:, None] * (x[:, None, :] @ P2)[:, 0] - b_eq
    zr = np.where(rows, z, 0.0)
    reduced = (c + np.repeat(y, A, axis=1) - gamma[:, None] * (P2 @ y[:, :, None])[:, :, 0]
               + (zr[:, None, :] @ G)[:, 0])
    reduced = np.where(columns, reduced, 0.0)
    ineq = np.where(rows, (G @ x[:, :, None])[:, :, 0], 0.0)
    primal_obj = np.einsum("bi,bi->b", c, x)
    dual_obj = -np.einsum("bs,bs->b", b_eq, y)
    return lp_residual_terms(eq, ineq, x, zr, reduced, primal_obj, dual_obj)


def verify_lp(problem: LinearProgram, solution: Solution, accuracy: Accuracy) -> Solution:
    """The solution with its residuals, or :class:`SolverError` if not optimal to the tolerance."""
    _require(solution)
    if solution.y is None or not np.logical_and.reduce(np.isfinite(solution.y), axis=None):
        raise SolverError(solution.backend, str(solution.status), "no dual multipliers")
    res = lp_residuals(problem, solution)
    check_residuals(solution.backend, str(solution.status), res, accuracy.verify(problem.scale))
    return replaced(solution, residuals=res)
