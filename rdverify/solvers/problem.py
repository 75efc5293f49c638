"""The problem and result types every backend shares (in the style of qpsolvers).

QP:  min ½ xᵀPx + qᵀx   s.t.  A x = b (optional),  G x ≤ h
LP:  min cᵀx            s.t.  A_eq x = b_eq,  G x ≤ h,  x ≥ 0

Duals use one sign convention for all backends (Lagrangian
L = f(x) + yᵀ(A x − b) + zᵀ(G x − h) − wᵀx, z ≥ 0, w ≥ 0), so that for the
QP  P x + q + Aᵀy + Gᵀz = 0  and for the LP  c + A_eqᵀy + Gᵀz = w ≥ 0.
Matrices may be dense numpy arrays or scipy.sparse matrices.  Every backend maps its own
status to one :class:`SolverStatus` and keeps its native status in ``info["native_status"]``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any

import numpy as np


class SolverStatus(StrEnum):
    """A backend's outcome, the same words for every backend."""

    OPTIMAL = "optimal"
    INFEASIBLE = "infeasible"
    UNBOUNDED = "unbounded"
    MAX_ITERATIONS = "max-iterations"
    NUMERICAL_ERROR = "numerical-error"
    NOT_OPTIMAL = "not-optimal"  # a structured guess (basis, active set) that is not the optimum
    UNKNOWN = "unknown"


IDENTITY_CACHE_MAX = 1 << 20
"""Identities of at most this many entries (8 MB) are made once per size by :func:`identity`."""
_IDENTITIES: dict[int, np.ndarray] = {}


def identity(n: int) -> np.ndarray:
    """The n×n identity as a read-only array, one shared array per size (up to
    IDENTITY_CACHE_MAX entries): the attack QP's P = I, which :func:`is_identity` then
    recognises without comparing it entry by entry."""
    eye = _IDENTITIES.get(n)
    if eye is None:
        eye = np.eye(n)
        eye.setflags(write=False)
        if n * n <= IDENTITY_CACHE_MAX:
            _IDENTITIES[n] = eye
    return eye


def is_shared_identity(P: Any) -> bool:
    """Whether P is the very array :func:`identity` returns for its size (an O(1) test; a P that
    is an identity but another array answers False: use :func:`is_identity`)."""
    return isinstance(P, np.ndarray) and P.ndim == 2 and _IDENTITIES.get(P.shape[0]) is P


def is_identity(P: Any) -> bool:
    """Whether P (a dense array or a scipy.sparse matrix) is a square identity matrix."""
    import scipy.sparse as sp

    if sp.issparse(P):
        P = P.tocoo()
        n = P.shape[0]
        return P.shape == (n, n) and P.nnz == n and bool(
            np.all(P.row == P.col) and np.all(P.data == 1.0)
        )
    P = np.asarray(P)
    if P.ndim != 2 or P.shape[0] != P.shape[1]:
        return False
    return _IDENTITIES.get(P.shape[0]) is P or bool(np.array_equal(P, np.eye(P.shape[0])))


@dataclass(frozen=True)
class QuadraticProgram:
    """min ½ xᵀPx + qᵀx  s.t.  A x = b,  G x ≤ h; ``scale`` sets the verification tolerances.

    ``gram``: GGᵀ on demand, if the caller can make it more cheaply than G Gᵀ (the attack: Φ's
    :attr:`~rdverify.core.neighbour.Neighbours.gram`); the ``active-set`` backend uses it, and
    its answer is verified from G as every answer is."""

    P: Any
    q: np.ndarray
    G: Any
    h: np.ndarray
    scale: float = 1.0
    A: Any | None = None
    b: np.ndarray | None = None
    gram: Callable[[], np.ndarray] | None = field(default=None, repr=False, compare=False)

    @property
    def n_eq(self) -> int:
        """The number of equality rows."""
        return 0 if self.A is None else int(self.A.shape[0])


@dataclass(frozen=True)
class BasisHint:
    """The defense LP's guessed optimal basis: ψ basic on ``choice(s)`` and on ``tight_cols``.

    ``extra_basic`` columns are always basic (the sparse defense's auxiliary variables).  Used
    by the ``tight-basis`` backend and to warm-start ``highspy``; ignored by the others.
    ``choice_factor``: the LU (lu, piv) of A_eq's columns at ``choice`` (the dense defense: the LU
    of I − γP_{π†}ᵀ kept with Φ) if the caller has it; ``tight-basis`` then solves the guessed
    basis from it (every vertex is still checked against the full systems).  ``gram``: GGᵀ of
    the inequality rows on demand (the dense defense: Φ_ΘΦ_Θᵀ from Φ's own Gram matrix), which
    ``tight-basis`` then uses instead of forming it.
    """

    n_states: int
    n_actions: int
    choice: np.ndarray
    tight_cols: np.ndarray
    extra_basic: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    choice_factor: tuple[np.ndarray, np.ndarray] | None = field(default=None, repr=False, compare=False)
    gram: Callable[[], np.ndarray] | None = field(default=None, repr=False, compare=False)

    @property
    def basic_columns(self) -> np.ndarray:
        """Every column of the guessed basis, sorted."""
        cols = np.arange(self.n_states) * self.n_actions + np.asarray(self.choice, dtype=np.int64)
        return np.sort(np.concatenate([cols, self.tight_cols, self.extra_basic]).astype(np.int64))


@dataclass(frozen=True)
class LinearProgram:
    """min cᵀx  s.t.  A_eq x = b_eq,  G x ≤ h,  x ≥ 0; ``scale`` sets the verification tolerances."""

    c: np.ndarray
    A_eq: Any
    b_eq: np.ndarray
    G: Any | None
    h: np.ndarray | None
    scale: float = 1.0
    hint: BasisHint | None = None


@dataclass(frozen=True)
class Solution:
    """A backend's answer.  ``residuals`` is filled in by certification."""

    backend: str
    status: SolverStatus
    success: bool
    x: np.ndarray | None
    z: np.ndarray | None  # inequality duals, ≥ 0
    y: np.ndarray | None = None  # equality duals
    objective: float = float("nan")
    solve_time: float = 0.0
    residuals: dict[str, float] = field(default_factory=dict)
    info: dict[str, Any] = field(default_factory=dict)

    @property
    def native_status(self) -> str:
        """The backend's own status word."""
        return str(self.info.get("native_status", self.status))


_SOLUTION_FIELDS = frozenset(f.name for f in dataclasses.fields(Solution))


def replaced(solution: Solution, **changes: Any) -> Solution:
    """``dataclasses.replace(solution, **changes)`` without replace's per-call walk over the
    fields (a few µs, several times per verified answer): :class:`Solution` has no
    ``__post_init__``, so its fields with the changes are what replace makes."""
    unknown = changes.keys() - _SOLUTION_FIELDS
    if unknown:
        raise TypeError(f"Solution has no field {sorted(unknown)[0]!r}")
    new = object.__new__(Solution)
    new.__dict__.update(solution.__dict__)
    new.__dict__.update(changes)
    return new
