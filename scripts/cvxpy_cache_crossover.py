"""Per-solve time of the cvxpy pipeline on the chain, cached parametrised problems vs plain builds
(docs/benchmarks.md, "The cvxpy backend: parametrised problems").

OPENBLAS_NUM_THREADS=1 python scripts/cvxpy_cache_crossover.py [SIZES]
prints medians of 15 interleaved runs, in ms."""
import sys
import time

import numpy as np

import rdverify.solvers.cvxpy_ as cv
from rdverify.envs.paper import chain
from rdverify.pipelines import run_attack, run_defense

LIMITS = {"cached": (cv.CACHE_MAX_PARAMETERS, 10**9), "plain": (0, 0)}
RUNS = 15


def once(m, limits: tuple[int, int]) -> tuple[float, float]:
    cv.CACHE_MAX_PARAMETERS, cv.CACHE_MAX_LP_PARAMETERS = limits
    t0 = time.perf_counter()
    att = run_attack("cvxpy+cvxpy", m, 0.1)
    t1 = time.perf_counter()
    run_defense("cvxpy+cvxpy", att.poisoned_mdp, epsilon_defense=None, epsilon_known=0.1)
    return t1 - t0, time.perf_counter() - t1


sizes = [int(s) for s in sys.argv[1].split(",")] if len(sys.argv) > 1 else [10, 20, 30, 40, 50, 70]
for S in sizes:
    m = chain(S)
    for lim in LIMITS.values():  # warm-up: compile the cached problems, import everything
        once(m, lim), once(m, lim)
    times: dict[str, list[tuple[float, float]]] = {k: [] for k in LIMITS}
    for _ in range(RUNS):  # interleaved, so that both modes see the same load
        for k, lim in LIMITS.items():
            times[k].append(once(m, lim))
    row = {k: np.median(np.array(v), axis=0) * 1e3 for k, v in times.items()}
    print(S, "  ".join(f"{k} attack {a:.1f} defense {d:.1f}" for k, (a, d) in row.items()), flush=True)
