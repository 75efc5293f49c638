"""rdverify: executable claims of "Defense Against Reward Poisoning Attacks in RL".

The data flow (DESIGN.md): Case -> attack -> Attack -> defend -> Defense -> bounds -> property.
"""

import os as _os

from threadpoolctl import threadpool_limits as _threadpool_limits

BLAS_THREADS_ENV = "RDVERIFY_BLAS_THREADS"
"""BLAS threads rdverify uses (default 1; 'auto' leaves the BLAS library's own default).

Every rdverify workload is a stream of small or medium dense/sparse solves, where
multi-threaded OpenBLAS costs more in synchronisation than it gains.  Measured on this
2-core machine (`rdverify bench --sizes 100 --pipelines active-set,piqp+scipy,cvxpy+cvxpy
--repeat 5`, before and with `OPENBLAS_NUM_THREADS=1` in the environment): chain-100
attack+defense 0.016 s → 0.0064 s (active-set) and 0.071 s → 0.036 s (piqp+scipy), while
cvxpy+cvxpy stayed at 0.15–0.20 s.  The limit is applied with threadpoolctl after numpy and
scipy have loaded their BLAS, so it also holds when rdverify is imported after numpy."""

if _os.environ.get(BLAS_THREADS_ENV, "1") != "auto":
    # threadpoolctl only limits the BLAS libraries already loaded: load numpy's and scipy's
    # (scipy bundles its own OpenBLAS, loaded with scipy.linalg) first, or the limit is a no-op.
    import numpy as _np  # noqa: F401
    import scipy.linalg as _sla  # noqa: F401

    _threadpool_limits(int(_os.environ.get(BLAS_THREADS_ENV, "1")), user_api="blas")

from rdverify.attack import Attack, attack  # noqa: E402
from rdverify.defense import Defense, defend  # noqa: E402
from rdverify.errors import InvalidInput, RdverifyError, SolverError  # noqa: E402
from rdverify.mdp import MDP  # noqa: E402

__version__ = "0.1.0"

__all__ = [
    "MDP",
    "Attack",
    "Defense",
    "InvalidInput",
    "RdverifyError",
    "SolverError",
    "attack",
    "defend",
    "__version__",
]
