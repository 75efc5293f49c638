"""CPU time of one pipeline's attack + defense on the chain, as `rdverify bench` runs them
(docs/benchmarks.md, "2026-12-16: chain 100 against issue 13, item 4").

python scripts/pipeline_cpu_time.py [S] [PIPELINE]   (default 100 active-set)

Single-threaded BLAS, as in a bench child; Φ's cache cleared before every run, as the bench does;
after 50 warm-up runs, 7 blocks of 100 runs: prints the smallest block mean of process CPU time
(user + system, so the kernel's page faults count), in ms, and the minor page faults per run.
CPU time, not wall-clock time, so that other jobs on a shared machine disturb it less; it is not
what the bench reports.
"""
import resource
import sys
import time

from rdverify.core.blas import limit_blas_threads
from rdverify.core.neighbour import clear_cache
from rdverify.envs.paper import PAPER_EPSILON, chain
from rdverify.pipelines import run_attack, run_defense

limit_blas_threads()
S = int(sys.argv[1]) if len(sys.argv) > 1 else 100
PIPELINE = sys.argv[2] if len(sys.argv) > 2 else "active-set"
mdp, eps = chain(S), PAPER_EPSILON["chain"]


def once() -> tuple[float, float]:
    clear_cache()
    t0 = time.process_time()
    att = run_attack(PIPELINE, mdp, eps)
    t1 = time.process_time()
    run_defense(PIPELINE, att.poisoned_mdp)
    return t1 - t0, time.process_time() - t1


for _ in range(50):
    once()
faults = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
blocks = [[once() for _ in range(100)] for _ in range(7)]
faults = (resource.getrusage(resource.RUSAGE_SELF).ru_minflt - faults) / 700
attack = min(sum(a for a, _ in b) / len(b) for b in blocks)
defense = min(sum(d for _, d in b) / len(b) for b in blocks)
print(f"chain {S} {PIPELINE}: attack {attack * 1e3:.3f} ms, defense {defense * 1e3:.3f} ms, "
      f"total {(attack + defense) * 1e3:.3f} ms (CPU time, smallest block mean of 7 x 100 runs); "
      f"{faults:.1f} minor page faults per run")
