"""HiGHS called directly (``highspy``) so that a simplex run can start from a guessed basis.

Used by the sparse defense: the basis "ψ basic on π†(s) and on the tight pairs, every Γ
constraint of Θ active, y basic" is close to optimal, and a warm-started dual simplex
repairs it in far fewer pivots than a cold start.  The duals are returned in the
convention of :mod:`rdverify.solvers.problem` and verified by the caller.

highspy (1.16) prints its banner ("Running HiGHS 1.16.0 …", two lines) from C++ on stdout
when the first ``Highs`` of a process is constructed, before any option can switch output off.
That one construction runs with file descriptor 1 captured (:func:`_new_highs`): the banner
is dropped, anything else it printed goes to stderr, so ``--json`` output stays one JSON
document and nothing but the banner is lost.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import sys
import tempfile
import time
from collections.abc import Iterator

import highspy
import numpy as np
import scipy.sparse as sp

from rdverify.core.tolerances import Accuracy
from rdverify.solvers.problem import LinearProgram, Solution, SolverStatus


def _status(status: object) -> SolverStatus:
    s = highspy.HighsModelStatus
    if status == s.kOptimal:
        return SolverStatus.OPTIMAL
    if status == s.kInfeasible:
        return SolverStatus.INFEASIBLE
    if status == s.kUnbounded:
        return SolverStatus.UNBOUNDED
    if status in (s.kIterationLimit, s.kTimeLimit):
        return SolverStatus.MAX_ITERATIONS
    return SolverStatus.UNKNOWN


_CONSTRUCTED = [False]
"""Whether this process has constructed a Highs already (and so had its banner printed)."""

BANNER_PREFIXES = ("Running HiGHS", "Includes third-party software", "Copyright (c)")
"""Lines of HiGHS's start-up banner (dropped); any other captured line goes to stderr."""


def _flush_c_stdio() -> None:
    with contextlib.suppress(Exception):  # no C library to flush: nothing was buffered there
        ctypes.CDLL(None).fflush(None)


@contextlib.contextmanager
def _captured_stdout() -> Iterator[list[str]]:
    """File descriptor 1 (C/C++ output included) goes to a temporary file inside the block; the
    list it yields receives the captured lines afterwards."""
    lines: list[str] = []
    sys.stdout.flush()
    _flush_c_stdio()
    saved = os.dup(1)
    with tempfile.TemporaryFile() as capture:
        try:
            os.dup2(capture.fileno(), 1)
            yield lines
        finally:
            _flush_c_stdio()  # C-buffered output lands in the file now, not on stdout at exit
            os.dup2(saved, 1)
            os.close(saved)
            capture.seek(0)
            lines.extend(capture.read().decode("utf-8", "replace").splitlines())


def _new_highs() -> highspy.Highs:
    """A ``Highs`` with its output switched off; the banner of the process's first one dropped."""
    if _CONSTRUCTED[0]:
        hs = highspy.Highs()
    else:
        with _captured_stdout() as printed:
            hs = highspy.Highs()
        _CONSTRUCTED[0] = True
        other = [ln for ln in printed if ln.strip() and not ln.startswith(BANNER_PREFIXES)]
        if other:
            sys.stderr.write("\n".join(other) + "\n")
    hs.setOptionValue("output_flag", False)
    return hs


def solve_lp_highspy(problem: LinearProgram, accuracy: Accuracy) -> Solution:
    """The LP by HiGHS's simplex, warm-started from ``problem.hint``'s basis when it has one."""
    basic_cols = None if problem.hint is None else problem.hint.basic_columns
    A_eq = sp.csr_matrix(problem.A_eq)
    n = A_eq.shape[1]
    G = sp.csr_matrix((0, n)) if problem.G is None else sp.csr_matrix(problem.G)
    h = np.zeros(0) if problem.h is None else np.asarray(problem.h, dtype=float)
    M = sp.vstack([A_eq, G], format="csr")
    m_eq, m = A_eq.shape[0], M.shape[0]
    inf = highspy.kHighsInf
    lower = np.concatenate([problem.b_eq, np.full(G.shape[0], -inf)])
    upper = np.concatenate([problem.b_eq, h])
    hs = _new_highs()
    tol = max(accuracy.eps, 1e-10)
    hs.setOptionValue("primal_feasibility_tolerance", tol)
    hs.setOptionValue("dual_feasibility_tolerance", tol)
    lp = highspy.HighsLp()
    lp.num_col_ = n
    lp.num_row_ = m
    lp.col_cost_ = np.asarray(problem.c, dtype=float)
    lp.col_lower_ = np.zeros(n)
    lp.col_upper_ = np.full(n, inf)
    lp.row_lower_ = lower
    lp.row_upper_ = upper
    lp.a_matrix_.format_ = highspy.MatrixFormat.kRowwise
    lp.a_matrix_.start_ = M.indptr.astype(np.int32)
    lp.a_matrix_.index_ = M.indices.astype(np.int32)
    lp.a_matrix_.value_ = M.data.astype(float)
    t0 = time.perf_counter()
    hs.passModel(lp)
    if basic_cols is not None:
        basis = highspy.HighsBasis()
        col = [highspy.HighsBasisStatus.kLower] * n
        for j in np.asarray(basic_cols, dtype=np.int64):
            col[int(j)] = highspy.HighsBasisStatus.kBasic
        n_basic_rows = m - len(basic_cols)
        row = [highspy.HighsBasisStatus.kUpper] * m
        # equality rows: nonbasic; if the guess has fewer basic columns than rows, make the
        # remaining inequality rows basic (their slack enters the basis)
        for i in range(m_eq, m_eq + max(0, n_basic_rows)):
            row[i] = highspy.HighsBasisStatus.kBasic
        basis.col_status = col
        basis.row_status = row
        basis.valid = True
        hs.setBasis(basis)
    hs.run()
    elapsed = time.perf_counter() - t0
    status = hs.getModelStatus()
    ok = status == highspy.HighsModelStatus.kOptimal
    sol = hs.getSolution()
    info = hs.getInfo()
    x = np.array(sol.col_value) if ok else None
    dual = -np.array(sol.row_dual) if ok else None
    return Solution(
        backend="highspy" + ("-warm" if basic_cols is not None else ""),
        status=_status(status),
        success=bool(ok),
        x=x,
        z=dual[m_eq:] if dual is not None else None,
        y=dual[:m_eq] if dual is not None else None,
        objective=float(info.objective_function_value) if ok else float("nan"),
        solve_time=elapsed,
        info={"iterations": int(info.simplex_iteration_count),
              "native_status": hs.modelStatusToString(status)},
    )
