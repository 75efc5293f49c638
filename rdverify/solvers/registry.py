"""The backend registry (in the style of qpsolvers): every solver is reached by name through here.

Each backend is a module of this package with one function per problem it solves, all with the
signature ``solve(problem, accuracy, **options) -> Solution``.  The function is looked up when
it is called (so backends import their library lazily, and a test may replace one), and
:func:`available` says which libraries are installed.  :func:`solve_qp` / :func:`solve_lp`
are the one certification path: solve, verify (:mod:`rdverify.solvers.certification`), and
polish an interior-point QP answer.
"""

from __future__ import annotations

import importlib
import importlib.util
from dataclasses import dataclass
from typing import Any, Literal

from rdverify.core.errors import InvalidInput
from rdverify.core.tolerances import DEFAULT, Accuracy
from rdverify.solvers.problem import LinearProgram, QuadraticProgram, Solution

Kind = Literal["qp", "lp"]


@dataclass(frozen=True)
class Backend:
    """A named solver: which module and function solve which problem, and with which library."""

    name: str
    kind: Kind
    module: str
    function: str
    library: str
    description: str


_BUILTIN: tuple[Backend, ...] = (
    Backend("piqp", "qp", "rdverify.solvers.piqp_", "solve_qp_piqp", "piqp",
            "piqp interior point (dense solver, sparse for large or sparse data)"),
    Backend("cvxpy", "qp", "rdverify.solvers.cvxpy_", "solve_qp_cvxpy", "cvxpy", "cvxpy with Clarabel"),
    Backend("active-set", "qp", "rdverify.solvers.activeset", "solve_qp_active_set", "scipy",
            "exact dual active-set method for projections (P = I); piqp if it does not settle"),
    Backend("scipy", "lp", "rdverify.solvers.scipy_", "solve_lp_highs", "scipy",
            "scipy.optimize.linprog (HiGHS)"),
    Backend("cvxpy", "lp", "rdverify.solvers.cvxpy_", "solve_lp_cvxpy", "cvxpy", "cvxpy with Clarabel"),
    Backend("highspy", "lp", "rdverify.solvers.highspy_", "solve_lp_highspy", "highspy",
            "HiGHS simplex, warm-started from the problem's basis hint"),
    Backend("piqp", "lp", "rdverify.solvers.piqp_", "solve_lp_piqp", "piqp",
            "piqp sparse interior point (no crossover)"),
    Backend("defense-ipm", "lp", "rdverify.solvers.defense_ipm", "solve_lp_defense_ipm", "pymetis",
            "Mehrotra interior point on the defense LP's reduced 2S x 2S system (no crossover)"),
    Backend("tight-basis", "lp", "rdverify.solvers.activeset", "solve_lp_tight_basis", "highspy",
            "the guessed optimal basis of the defense LP (exact vertex); HiGHS warm-started from it "
            "if it is not optimal"),
)

BACKENDS: list[Backend] = list(_BUILTIN)
"""Every registered backend (the built-in ones, then those added by :func:`register_backend`)."""

QP_BACKENDS = tuple(b.name for b in _BUILTIN if b.kind == "qp")
LP_BACKENDS = tuple(b.name for b in _BUILTIN if b.kind == "lp")


def register_backend(entry: Backend) -> Backend:
    """Add a backend (``CONTRIBUTING.md``: adding a backend); its name must be new for its kind."""
    if any(b.kind == entry.kind and b.name == entry.name for b in BACKENDS):
        raise ValueError(f"{entry.kind} backend '{entry.name}' is already registered")
    BACKENDS.append(entry)
    return entry


def names(kind: Kind) -> tuple[str, ...]:
    """The names of every registered backend of ``kind``."""
    return tuple(b.name for b in BACKENDS if b.kind == kind)


def backend(kind: Kind, name: str) -> Backend:
    """The registered backend, or :class:`InvalidInput` naming the choices."""
    for b in BACKENDS:
        if b.kind == kind and b.name == name:
            return b
    what = "attack" if kind == "qp" else "defense"
    raise InvalidInput(f"unknown {what} backend '{name}' (choose from {', '.join(names(kind))})")


def available(kind: Kind) -> tuple[str, ...]:
    """The backends of ``kind`` whose library is installed."""
    return tuple(b.name for b in BACKENDS if b.kind == kind and importlib.util.find_spec(b.library))


def import_backends() -> tuple[str, ...]:
    """Import every registered backend's module now (each is otherwise imported on first use);
    returns the modules imported.  A process that forks workers calls it first, so that the
    workers share the imported libraries instead of each importing them again (cvxpy alone:
    0.8–1.6 s, docs/benchmarks.md); a backend whose library is missing is skipped (its
    pipeline reports the error when it is used)."""
    done = []
    for module in dict.fromkeys(b.module for b in BACKENDS):
        try:
            importlib.import_module(module)
        except ImportError:
            continue
        done.append(module)
    return tuple(done)


def raw_solve(kind: Kind, name: str, problem: Any, accuracy: Accuracy = DEFAULT, **options: Any) -> Solution:
    """The backend's own answer, not yet verified (callers verify it, or use solve_qp/solve_lp)."""
    b = backend(kind, name)
    function = getattr(importlib.import_module(b.module), b.function)
    solution: Solution = function(problem, accuracy, **options)
    return solution


def solve_qp(problem: QuadraticProgram, backend: str = "piqp", accuracy: Accuracy = DEFAULT,
             **options: Any) -> Solution:
    """Solve and verify a QP; raises SolverError unless optimal and verified.

    A verified interior-point answer is then polished to the exact KKT point of its active set
    when that point verifies to the solver accuracy (:func:`certification.polish_qp`).
    """
    from rdverify.solvers.certification import polish_qp, verify_qp

    solution = verify_qp(problem, raw_solve("qp", backend, problem, accuracy, **options), accuracy)
    if solution.info.get("interior_point", True):
        solution = polish_qp(problem, solution, accuracy)
    return solution


def solve_lp(problem: LinearProgram, backend: str = "scipy", accuracy: Accuracy = DEFAULT,
             **options: Any) -> Solution:
    """Solve and verify an LP; raises SolverError unless optimal and verified."""
    from rdverify.solvers.certification import verify_lp

    return verify_lp(problem, raw_solve("lp", backend, problem, accuracy, **options), accuracy)
