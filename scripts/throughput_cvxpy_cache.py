"""cvxpy's compiled-problem cache across runs of `rdverify bench --throughput` in one process
(docs/benchmarks.md, "2026-12-17: batched throughput, medians of 5 runs").

python scripts/throughput_cvxpy_cache.py [PIPELINES]   (default active-set,cvxpy+cvxpy)

Three single runs (`throughput(..., repeat=1)`, each with its own warm-up) on the same 200 seeded
instances; after each, the instances/s of every pipeline and what this thread's cvxpy cache did
during it (`rdverify.solvers.cvxpy_.cache_info()`: solves through a compiled problem, problems
compiled, problems built for one solve) and how many entries it holds.
"""
import sys

from rdverify.core.blas import limit_blas_threads
from rdverify.solvers import cvxpy_
from rdverify.tools.bench import throughput

limit_blas_threads()
pipelines = (sys.argv[1] if len(sys.argv) > 1 else "active-set,cvxpy+cvxpy").split(",")
for k in range(3):
    before = cvxpy_.cache_info()
    rows = throughput(pipelines, repeat=1)
    after = cvxpy_.cache_info()
    rates = ", ".join(f"{r['pipeline']} {r['per_second']:.1f}" for r in rows)
    during = ", ".join(f"{key} {after[key] - before[key]}" for key in ("hits", "compiled", "plain"))
    print(f"run {k + 1}: {rates} instances/s; cvxpy cache: {during}; {after['entries']} entries")
