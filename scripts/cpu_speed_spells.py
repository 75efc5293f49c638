"""How steady this machine's CPU speed is, and what it does to a fast benchmark row
(docs/benchmarks.md, "2026-12-17 (third)").

python scripts/cpu_speed_spells.py loop SECONDS
    A fixed piece of work (200 solves of one 100 × 100 system, single-threaded BLAS) timed
    back to back for SECONDS: prints the count, min, median and max in ms, the fraction of
    timings under 1.4 × the minimum ("fast") and every k-th timing in order.

python scripts/cpu_speed_spells.py child CHILDREN
    CHILDREN forked children one after another, as `rdverify bench` made its rows before they
    were interleaved: each runs `active-set` attack + defense on the 100-state chain 12 times
    (its own Φ each time) and prints every run's ms and the median of runs 2–12.
"""

from __future__ import annotations

import multiprocessing as mp
import statistics
import sys
import time

import numpy as np

from rdverify.core.blas import limit_blas_threads


def loop(seconds: float) -> None:
    limit_blas_threads()
    rng = np.random.default_rng(0)
    a = rng.random((100, 100)) + 100 * np.eye(100)
    b = rng.random(100)
    out: list[float] = []
    end = time.perf_counter() + seconds
    while time.perf_counter() < end:
        t0 = time.perf_counter()
        for _ in range(200):
            np.linalg.solve(a, b)
        out.append((time.perf_counter() - t0) * 1e3)
    fast = sum(t < 1.4 * min(out) for t in out) / len(out)
    print(f"{len(out)} timings: min {min(out):.1f} ms, median {statistics.median(out):.1f} ms, "
          f"max {max(out):.1f} ms; fast {fast:.2f}")
    print("in order:", [round(t, 1) for t in out[:: max(1, len(out) // 40)]])


def _child(conn) -> None:  # type: ignore[no-untyped-def]
    from rdverify.tools.bench import bench_instance, timed_run

    limit_blas_threads()
    mdp, eps = bench_instance("chain", 100, "active-set")
    out = []
    for _ in range(12):
        att_s, def_s, _, _ = timed_run("active-set", mdp, eps)
        out.append(round((att_s + def_s) * 1e3, 2))
    conn.send(out)


def child(children: int) -> None:
    import rdverify.pipelines  # noqa: F401 (imported before the fork, as the bench does)

    ctx = mp.get_context("fork")
    for _ in range(children):
        parent, conn = ctx.Pipe(duplex=False)
        proc = ctx.Process(target=_child, args=(conn,))
        proc.start()
        runs = parent.recv()
        proc.join()
        print(runs, "median of runs 2-12:", statistics.median(runs[1:]))


if __name__ == "__main__":
    {"loop": lambda n: loop(float(n)), "child": lambda n: child(int(n))}[sys.argv[1]](sys.argv[2])
