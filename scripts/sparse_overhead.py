"""The sparse pipeline's per-instance cost on small hunt-profile MDPs (docs/benchmarks.md, "The
sparse pipeline's structures once per instance").

    python scripts/sparse_overhead.py [CASES]

draws CASES (default 150) hunt-profile cases (``cases(target="any")``, Hypothesis seed 1, the
generate phase only) and prints, per attack + defense (``run_attack``, then ``run_defense`` of
the poisoned MDP) of the ``sparse`` pipeline, the compressed sparse matrices scipy constructed
and the CPU milliseconds (minimum and median of 5 passes over the cases).
"""

from __future__ import annotations

import sys
import time

import scipy.sparse._compressed as compressed
from hypothesis import Phase, given, seed, settings
from rdverify.strategies import cases

from rdverify.core.blas import limit_blas_threads
from rdverify.pipelines import run_attack, run_defense
from rdverify.suite import profiles
from rdverify.suite.case import Case

count = int(sys.argv[1]) if len(sys.argv) > 1 else 150
profiles.select(profiles.HUNT)
limit_blas_threads()
drawn: list[Case] = []


@seed(1)
@settings(max_examples=count, database=None, phases=[Phase.generate], deadline=None)
@given(cases(target="any"))
def collect(case: Case) -> None:
    drawn.append(case)


collect()


def both(case: Case) -> None:
    att = run_attack("sparse", case.mdp, case.epsilon)
    run_defense("sparse", att.poisoned_mdp)


for case in drawn[:10]:  # warm-up: imports
    both(case)
built = [0]
original = compressed._cs_matrix.__init__


def counted(self, *args, **kwargs):  # type: ignore[no-untyped-def]
    built[0] += 1
    original(self, *args, **kwargs)


compressed._cs_matrix.__init__ = counted  # type: ignore[method-assign]
for case in drawn:
    both(case)
compressed._cs_matrix.__init__ = original  # type: ignore[method-assign]
passes = []
for _ in range(5):
    t0 = time.process_time()
    for case in drawn:
        both(case)
    passes.append((time.process_time() - t0) / len(drawn))
passes.sort()
print(f"{len(drawn)} cases: {built[0] / len(drawn):.1f} compressed sparse matrices per attack + defense, "
      f"{1e3 * passes[0]:.2f} ms CPU (median {1e3 * passes[2]:.2f})")
