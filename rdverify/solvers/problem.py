"""The problem and result types every backend shares.

QP:  min ½ xᵀPx + qᵀx   s.t.  G x ≤ h
LP:  min cᵀx            s.t.  A_eq x = b_eq,  G x ≤ h,  x ≥ 0

Duals use one sign convention for all backends (Lagrangian
L = f(x) + yᵀ(A_eq x − b_eq) + zᵀ(G x − h) − wᵀx, z ≥ 0, w ≥ 0), so that for the
QP  P x + q + Gᵀz = 0  and for the LP  c + A_eqᵀy + Gᵀz = w ≥ 0.
Matrices may be dense numpy arrays or scipy.sparse matrices.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np


@dataclass(frozen=True)
class QuadraticProgram:
    P: Any
    q: np.ndarray
    G: Any
    h: np.ndarray
    scale: float = 1.0


@dataclass(frozen=True)
class LinearProgram:
    c: np.ndarray
    A_eq: Any
    b_eq: np.ndarray
    G: Any | None
    h: np.ndarray | None
    scale: float = 1.0


@dataclass(frozen=True)
class Solution:
    """A backend's answer.  ``residuals`` is filled in by verification."""

    backend: str
    status: str
    success: bool
    x: np.ndarray | None
    z: np.ndarray | None  # inequality duals, ≥ 0
    y: np.ndarray | None = None  # equality duals (LP)
    objective: float = float("nan")
    solve_time: float = 0.0
    residuals: dict[str, float] = field(default_factory=dict)
    info: dict[str, Any] = field(default_factory=dict)
