"""Where an instance of `rdverify bench --throughput` spends its CPU time, per step
(docs/benchmarks.md, "2026-12-16: chain 100 and throughput against issue 13, item 4").

python scripts/throughput_cpu_split.py [PIPELINE]   (default active-set)

The bench's 200 seeded instances (seed 0) through `property_pipeline`'s steps, single-threaded
BLAS, Φ's cache cleared before each instance; one untimed pass, then two timed passes: prints the
mean process CPU time per instance of each step, in ms.
"""
import sys
import time

import numpy as np

from rdverify.core.blas import limit_blas_threads
from rdverify.core.influence import beta_mu, mu_min, zeta
from rdverify.core.neighbour import clear_cache
from rdverify.pipelines import run_attack, run_defense
from rdverify.tools.bench import THROUGHPUT_INSTANCES, random_instance

limit_blas_threads()
PIPELINE = sys.argv[1] if len(sys.argv) > 1 else "active-set"
rng = np.random.default_rng(0)
cases = [random_instance(rng) for _ in range(THROUGHPUT_INSTANCES)]
steps = dict.fromkeys(("attack", "defense", "zeta", "beta_mu", "mu_min"), 0.0)
for timed in (False, True, True):
    for mdp, eps in cases:
        clear_cache()
        t = [time.process_time()]
        att = run_attack(PIPELINE, mdp, eps)
        t.append(time.process_time())
        dfn = run_defense(PIPELINE, att.poisoned_mdp)
        t.append(time.process_time())
        zeta(dfn.mdp, dfn.nb, dfn.tight_rows, dfn.psi)
        t.append(time.process_time())
        beta_mu(dfn.nb)
        t.append(time.process_time())
        mu_min(mdp)
        t.append(time.process_time())
        if timed:
            for k, name in enumerate(steps):
                steps[name] += t[k + 1] - t[k]
n = 2 * len(cases)
print(f"{PIPELINE}: " + ", ".join(f"{name} {v / n * 1e3:.3f} ms" for name, v in steps.items())
      + f"; total {sum(steps.values()) / n * 1e3:.3f} ms per instance (CPU time)")
