"""Cholesky factorisations of the Gram matrices H = GGᵀ of the active-set attack and of the
defense's target basis, by LAPACK potrf/potrs called directly (the scipy.linalg wrappers
cost 10–25 µs of Python per call, more than the factorisation of these small systems).

The lower factor H = LLᵀ is the one used: OpenBLAS's potrf is faster for it than for UᵀU at
the sizes of the benchmark's MDPs (chain 100 factorises H at n = 100 and Θ's block at n = 90:
27.5 and 22.5 µs against 32.3 and 26.4 µs on the benchmark machine, measured by
``python scripts/cholesky_triangle.py 5``); its other triangle is left as it was (potrs reads
only the factor's own triangle).
"""

from __future__ import annotations

import numpy as np
import scipy.linalg as sla

_potrf, _potrs = sla.lapack.get_lapack_funcs(("potrf", "potrs"), (np.zeros(1),))


def factor(H: np.ndarray, overwrite: bool = False) -> np.ndarray | None:
    """The Cholesky factor of the symmetric H (its lower triangle: H = LLᵀ), or None if H is not
    positive definite to working precision; ``overwrite``: H, the caller's own, may hold it."""
    c, info = _potrf(H, lower=True, overwrite_a=overwrite, clean=False)
    return c if info == 0 else None


def solve(c: np.ndarray, b: np.ndarray, overwrite: bool = False) -> np.ndarray:
    """H⁻¹b from :func:`factor`'s factor of H (b a vector or a matrix of right-hand sides)."""
    x, info = _potrs(c, b, lower=True, overwrite_b=overwrite)
    if info != 0:  # pragma: no cover - only for malformed arguments
        raise ValueError(f"potrs failed ({info})")
    return x
