"""How many BLAS threads rdverify's own entry points use (default 1; ``auto`` leaves the library's default).

Every rdverify workload is a stream of small or medium dense/sparse solves, where
multi-threaded OpenBLAS costs more in synchronisation than it gains (measurements in
``docs/benchmarks.md``).  Importing rdverify changes nothing: the limit is applied only by
rdverify's entry points — the CLI and its worker processes for the whole process
(:func:`limit_blas_threads`), the property runner for the duration of a run
(:func:`blas_threads`, restored afterwards) — so other code in the same process keeps its
own BLAS settings.  Set ``RDVERIFY_BLAS_THREADS=N`` or ``=auto`` to change it.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator

BLAS_THREADS_ENV = "RDVERIFY_BLAS_THREADS"


def blas_thread_count() -> int | None:
    """The configured thread count (None: ``auto``, leave BLAS alone)."""
    value = os.environ.get(BLAS_THREADS_ENV, "1").strip()
    if value == "auto":
        return None
    try:
        n = int(value)
    except ValueError:
        n = 1
    return max(1, n)


def _load_blas() -> None:
    # threadpoolctl only limits the BLAS libraries already loaded: load numpy's and scipy's
    # (scipy bundles its own OpenBLAS, loaded with scipy.linalg) first, or the limit is a no-op.
    import numpy  # noqa: F401
    import scipy.linalg  # noqa: F401


def limit_blas_threads() -> None:
    """Limit BLAS threads for the rest of this process (the CLI and rdverify's worker processes)."""
    n = blas_thread_count()
    if n is None:
        return
    from threadpoolctl import threadpool_limits

    _load_blas()
    threadpool_limits(n, user_api="blas")


@contextlib.contextmanager
def blas_threads() -> Iterator[None]:
    """Limit BLAS threads inside the ``with`` block only (the property runner under pytest)."""
    n = blas_thread_count()
    if n is None:
        yield
        return
    from threadpoolctl import threadpool_limits

    _load_blas()
    with threadpool_limits(n, user_api="blas"):
        yield
