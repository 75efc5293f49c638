"""Solvers: problem types, one certification path, one module per backend, a registry.

Owns :class:`QuadraticProgram` / :class:`LinearProgram` / :class:`Solution` (one sign
convention for every backend), the statuses (:class:`SolverStatus`), the backends (piqp,
cvxpy/Clarabel, scipy/HiGHS, highspy, the exact active-set and tight-basis methods), reached
only by name through :mod:`~rdverify.solvers.registry`, and the certification of every answer
(:mod:`~rdverify.solvers.certification`: residuals, verification, polishing).  May import only
:mod:`rdverify.core`.
"""

from rdverify.solvers.problem import BasisHint, LinearProgram, QuadraticProgram, Solution, SolverStatus
from rdverify.solvers.registry import (
    LP_BACKENDS,
    QP_BACKENDS,
    Backend,
    available,
    raw_solve,
    register_backend,
    solve_lp,
    solve_qp,
)

__all__ = [
    "LP_BACKENDS",
    "QP_BACKENDS",
    "Backend",
    "BasisHint",
    "LinearProgram",
    "QuadraticProgram",
    "Solution",
    "SolverStatus",
    "available",
    "raw_solve",
    "register_backend",
    "solve_lp",
    "solve_qp",
]
