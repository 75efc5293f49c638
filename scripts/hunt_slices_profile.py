"""Where a hunt worker's time goes: hunt slices run in this process, as a fork-pool worker runs
them (docs/benchmarks.md, "Hunt speed").

    python scripts/hunt_slices_profile.py SECONDS [PROPERTY ...]

runs :func:`rdverify.campaign.timeslice.run_slice` for each property (default: every claim and
conjecture) for SECONDS each, with a directory example database and the workers' report sink in
a temporary directory, one after the other in one warm process (solver libraries imported once,
as in a kept worker).  Prints the examples/s, the wall-clock seconds inside each pipeline's
attack and defense, Python's garbage collection and the cvxpy backend's cache counters.
Set ``PROFILE=FILE`` to write a cProfile of the slices, ``CVXPY_CACHE_SIZE=N`` to give the cvxpy
backend's cache of parametrised problems another size.
"""

from __future__ import annotations

import collections
import cProfile
import dataclasses
import gc
import os
import sys
import tempfile
import time
from typing import Any

from rdverify.campaign.database import open_database, prepare
from rdverify.campaign.pool import Task, _PipeSink
from rdverify.campaign.timeslice import run_slice
from rdverify.core.blas import limit_blas_threads
from rdverify.pipelines import registry
from rdverify.suite import profiles
from rdverify.suite.property import Kind, all_properties

seconds = float(sys.argv[1]) if len(sys.argv) > 1 else 4.0
limit_blas_threads()
if os.environ.get("CVXPY_CACHE_SIZE"):
    import rdverify.solvers.cvxpy_ as cvxpy_backend

    cvxpy_backend.CACHE_SIZE = int(os.environ["CVXPY_CACHE_SIZE"])
props = all_properties()
chosen = sys.argv[2:] or [p.id for p in props.values() if p.kind in (Kind.CLAIM, Kind.CONJECTURE)]

spent: collections.Counter[tuple[str, str]] = collections.Counter()
calls: collections.Counter[tuple[str, str]] = collections.Counter()


def timed(name: str, kind: str, fn: Any) -> Any:
    def run(*args: Any, **kwargs: Any) -> Any:
        t0 = time.perf_counter()
        try:
            return fn(*args, **kwargs)
        finally:
            spent[(name, kind)] += time.perf_counter() - t0
            calls[(name, kind)] += 1

    return run


for name, pipe in list(registry.PIPELINES.items()):
    registry.PIPELINES[name] = dataclasses.replace(pipe, attack_fn=timed(name, "attack", pipe.attack_fn),
                                                   defense_fn=timed(name, "defense", pipe.defense_fn))

collected: collections.Counter[str] = collections.Counter()
started = [0.0]


def on_gc(phase: str, info: dict[str, int]) -> None:
    if phase == "start":
        started[0] = time.perf_counter()
    else:
        collected[f"generation {info['generation']}"] += time.perf_counter() - started[0]


gc.callbacks.append(on_gc)
tmp = tempfile.mkdtemp(prefix="rdverify-slices-")
database = str(prepare(os.path.join(tmp, "hunt-db")))
messages: list[Any] = []
profile = cProfile.Profile() if os.environ.get("PROFILE") else None
t0 = time.perf_counter()
if profile is not None:
    profile.enable()
examples = 0
for i, prop_id in enumerate(chosen):
    task = Task(i, prop_id, time.time() + seconds, "hunt", profiles.HUNT, tmp, database, 1000 + i, None)
    result = run_slice(task, _PipeSink(task, messages.append), lambda: False, open_database(database))
    examples += result["examples"]
if profile is not None:
    profile.disable()
    profile.dump_stats(os.environ["PROFILE"])
wall = time.perf_counter() - t0
print(f"{len(chosen)} properties, {examples} examples in {wall:.1f} s: {examples / wall:.2f} examples/s")
for key in sorted(spent, key=lambda k: -spent[k]):
    print(f"  {key[0]:12s} {key[1]:8s} {spent[key]:7.2f} s  {calls[key]:6d} calls  "
          f"{1e3 * spent[key] / calls[key]:6.2f} ms/call  {100 * spent[key] / wall:5.1f} %")
print(f"  garbage collection {sum(collected.values()):.2f} s "
      f"({', '.join(f'{k}: {v:.2f} s' for k, v in sorted(collected.items()))})")
if "rdverify.solvers.cvxpy_" in sys.modules:
    print("  cvxpy cache", sys.modules["rdverify.solvers.cvxpy_"].cache_info())
