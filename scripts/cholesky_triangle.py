"""Time LAPACK potrf (scipy's OpenBLAS) for the upper (UᵀU) and the lower (LLᵀ) factor of Gram
matrices of the benchmark's sizes, one BLAS thread, pinned to the last CPU when possible:

    python scripts/cholesky_triangle.py [REPEATS]

Prints the best of REPEATS (default 7) timings of 1000 calls, in µs a call, for n = 50, 90, 100
and 150 (chain 100: the attack factorises a 100 × 100 H, the defense Θ's 90 × 90 block).
rdverify.solvers.cholesky uses the lower factor.
"""

from __future__ import annotations

import os
import sys
import timeit

import numpy as np
import scipy.linalg as sla
from threadpoolctl import threadpool_limits


def main(repeats: int) -> None:
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {max(os.sched_getaffinity(0))})
    threadpool_limits(1, user_api="blas")
    potrf, = sla.lapack.get_lapack_funcs(("potrf",), (np.zeros(1),))
    rng = np.random.default_rng(0)
    print(f"{'n':>4} {'upper µs':>10} {'lower µs':>10}")
    for n in (50, 90, 100, 150):
        X = rng.standard_normal((n, 2 * n))
        H = X @ X.T
        upper = min(timeit.repeat(lambda H=H: potrf(H, lower=False, clean=True), number=1000, repeat=repeats))
        lower = min(timeit.repeat(lambda H=H: potrf(H, lower=True, clean=False), number=1000, repeat=repeats))
        print(f"{n:>4} {upper * 1e3:>10.1f} {lower * 1e3:>10.1f}")


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 7)
