"""Where a batched `active-set` instance of `rdverify bench --throughput` spends its CPU time
(docs/benchmarks.md, "2026-12-16: batched throughput against issue 13, item 4").

python scripts/throughput_batch_split.py

The bench's 200 seeded instances (seed 0) in its 5 blocks of 40, each block through
`property_batch`'s steps (attack_stacked, defend_attacked, bound_quantities_batch),
single-threaded BLAS, Φ's cache cleared before each block; one untimed pass, then five timed
passes: prints the mean process CPU time per instance of each step, in ms.
"""
import time

import numpy as np

from rdverify.core.blas import limit_blas_threads
from rdverify.core.neighbour import clear_cache
from rdverify.pipelines.attack import attack_stacked
from rdverify.pipelines.defense import defend_attacked
from rdverify.tools.bench import (
    THROUGHPUT_BLOCKS,
    THROUGHPUT_INSTANCES,
    bound_quantities_batch,
    random_instance,
)

limit_blas_threads()
rng = np.random.default_rng(0)
cases = [random_instance(rng) for _ in range(THROUGHPUT_INSTANCES)]
bounds = np.linspace(0, len(cases), THROUGHPUT_BLOCKS + 1).astype(int)
blocks = [cases[bounds[b]:bounds[b + 1]] for b in range(THROUGHPUT_BLOCKS)]
steps = dict.fromkeys(("attack", "defense", "zeta, beta_mu, mu_min"), 0.0)
PASSES = 5
for timed in (False, *([True] * PASSES)):
    for block in blocks:
        clear_cache()
        t = [time.process_time()]
        atts = attack_stacked([m for m, _ in block], [e for _, e in block])
        t.append(time.process_time())
        batch = defend_attacked(atts)
        t.append(time.process_time())
        bound_quantities_batch(batch)
        t.append(time.process_time())
        if timed:
            for k, name in enumerate(steps):
                steps[name] += t[k + 1] - t[k]
per = {name: 1e3 * v / (PASSES * len(cases)) for name, v in steps.items()}
print("active-set, batched: " + ", ".join(f"{k} {v:.3f} ms" for k, v in per.items())
      + f"; total {sum(per.values()):.3f} ms per instance (CPU time)")
