"""Interchangeable solver backends over one problem/result type (in the style of qpsolvers).

``solve_qp(problem, backend)`` and ``solve_lp(problem, backend)`` dispatch by
name; every backend returns a :class:`~rdverify.solvers.problem.Solution`, and
:mod:`rdverify.solvers.certification` checks it (feasibility, KKT residuals, duality
gap) before anyone may use its numbers.
"""

from __future__ import annotations

from collections.abc import Callable

from rdverify.core.errors import InvalidInput
from rdverify.core.tolerances import DEFAULT, Accuracy
from rdverify.solvers.problem import LinearProgram, QuadraticProgram, Solution

QP_BACKENDS = ("piqp", "cvxpy")
LP_BACKENDS = ("scipy", "cvxpy")


def _qp_solver(name: str) -> Callable[..., Solution]:
    if name == "piqp":
        from rdverify.solvers.piqp_ import solve_qp_piqp

        return solve_qp_piqp
    if name == "cvxpy":
        from rdverify.solvers.cvxpy_ import solve_qp_cvxpy

        return solve_qp_cvxpy
    raise InvalidInput(f"unknown attack backend '{name}' (choose from {', '.join(QP_BACKENDS)})")


def _lp_solver(name: str) -> Callable[..., Solution]:
    if name == "scipy":
        from rdverify.solvers.scipy_ import solve_lp_highs

        return solve_lp_highs
    if name == "cvxpy":
        from rdverify.solvers.cvxpy_ import solve_lp_cvxpy

        return solve_lp_cvxpy
    raise InvalidInput(f"unknown defense backend '{name}' (choose from {', '.join(LP_BACKENDS)})")


def solve_qp(
    problem: QuadraticProgram, backend: str = "piqp", accuracy: Accuracy = DEFAULT, **options
) -> Solution:
    """Solve and verify a QP; raises SolverError unless optimal and verified.

    A verified answer is then polished to the exact KKT point of its active set when
    that point verifies to the solver accuracy (see :func:`verify.polish_qp`).
    """
    from rdverify.solvers.certification import polish_qp, verify_qp

    solution = _qp_solver(backend)(problem, accuracy, **options)
    return polish_qp(problem, verify_qp(problem, solution, accuracy), accuracy)


def solve_lp(
    problem: LinearProgram, backend: str = "scipy", accuracy: Accuracy = DEFAULT, **options
) -> Solution:
    """Solve and verify an LP; raises SolverError unless optimal and verified."""
    from rdverify.solvers.certification import verify_lp

    solution = _lp_solver(backend)(problem, accuracy, **options)
    return verify_lp(problem, solution, accuracy)


__all__ = [
    "LP_BACKENDS",
    "QP_BACKENDS",
    "LinearProgram",
    "QuadraticProgram",
    "Solution",
    "solve_lp",
    "solve_qp",
]
