"""A/B of two checkouts' attack + defense wall time on the chain, both in one process, run for run
(docs/benchmarks.md, "2026-12-17 (sixth)").

python scripts/ab_in_process.py BASE_CHECKOUT NEW_CHECKOUT [RUNS] [S] [PIPELINE]
    (default 2000 runs of chain 100, active-set)

Copies each checkout's ``rdverify`` package into a temporary directory under another name
(``rdverify_a``, ``rdverify_b``: every ``rdverify`` in its sources renamed, so that both import
side by side, each with its own caches), then times one attack + defense of each in turn, ABAB
then BABA, RUNS times, with Φ's cache cleared before every run as the bench does.  Prints the
two medians, their ratio NEW / BASE, and the median, min and max of the ratios of blocks of 50
runs.  Two runs of the two versions are microseconds apart, so a change of the machine's speed
(twofold within seconds on the benchmark machine, which no whole-process A/B cancels) falls on
both alike; the same checkout against itself gave 0.986 (blocks: 0.996) in 1000 runs.
"""

from __future__ import annotations

import importlib
import re
import shutil
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

BLOCK = 50
NAMES = ("rdverify_a", "rdverify_b")


def _copy(checkout: str, into: Path, name: str) -> None:
    """``checkout``'s rdverify package as ``into/name``, every ``rdverify`` renamed ``name``."""
    shutil.copytree(Path(checkout) / "rdverify", into / name, ignore=shutil.ignore_patterns("__pycache__"))
    for path in (into / name).rglob("*.py"):
        path.write_text(re.sub(r"\brdverify\b", name, path.read_text()))


def _runner(name: str, states: int, pipeline: str) -> Callable[[], object]:
    importlib.import_module(f"{name}.core.blas").limit_blas_threads()
    neighbour = importlib.import_module(f"{name}.core.neighbour")
    paper = importlib.import_module(f"{name}.envs.paper")
    pipelines = importlib.import_module(f"{name}.pipelines")
    mdp, eps = paper.chain(states), paper.PAPER_EPSILON["chain"]

    def once() -> object:
        neighbour.clear_cache()
        return pipelines.run_defense(pipeline, pipelines.run_attack(pipeline, mdp, eps).poisoned_mdp)

    return once


def main(base: str, new: str, runs: int, states: int, pipeline: str) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        for checkout, name in zip((base, new), NAMES, strict=True):
            _copy(checkout, Path(tmp), name)
        sys.path.insert(0, tmp)
        fns = [_runner(name, states, pipeline) for name in NAMES]
        for fn in fns:  # warm-up
            for _ in range(100):
                fn()
        times: list[list[float]] = [[], []]
        clock = time.perf_counter
        for i in range(runs):
            for j in ((0, 1) if i % 2 == 0 else (1, 0)):
                t0 = clock()
                fns[j]()
                times[j].append(clock() - t0)
    a, b = (statistics.median(t) for t in times)
    blocks = [statistics.median(times[1][k:k + BLOCK]) / statistics.median(times[0][k:k + BLOCK])
              for k in range(0, runs - BLOCK + 1, BLOCK)]
    print(f"chain {states} {pipeline}: base {a * 1e3:.3f} ms, new {b * 1e3:.3f} ms (medians of {runs} runs "
          f"each), ratio new/base {b / a:.4f}; blocks of {BLOCK}: median {statistics.median(blocks):.4f} "
          f"(min {min(blocks):.3f}, max {max(blocks):.3f})")


if __name__ == "__main__":
    argv = sys.argv[1:]
    if len(argv) < 2:
        raise SystemExit(__doc__)
    main(argv[0], argv[1], int(argv[2]) if len(argv) > 2 else 2000, int(argv[3]) if len(argv) > 3 else 100,
         argv[4] if len(argv) > 4 else "active-set")
