"""Examples until the first violation of each canary (docs/power.md, canary strength).

python scripts/canary_strength.py PROFILE SEEDS [CAP [TIME_CAP [CANARY,…]]]
e.g. python scripts/canary_strength.py hunt 0,1,2,…,19 0 600 — one JSON line per canary and seed."""
import json
import sys
import time

import hypothesis

from rdverify.suite import profiles
from rdverify.suite.compat import reseed_forked_worker
from rdverify.suite.property import all_properties
from rdverify.suite.runner import run_property

profile = sys.argv[1]
seeds = [int(s) for s in sys.argv[2].split(",")] if len(sys.argv) > 2 and sys.argv[2] != "none" else [None]
cap = (int(sys.argv[3]) or None) if len(sys.argv) > 3 else None
time_cap = float(sys.argv[4]) if len(sys.argv) > 4 else 600.0
only = sys.argv[5].split(",") if len(sys.argv) > 5 else None
profiles.select(profile)
canaries = [p for p in all_properties().values() if p.kind == "canary" and (not only or p.id in only)]
for prop in canaries:
    budget = prop.max_examples or profiles.PROFILES["ci"].max_examples
    for seed in seeds:
        first = {}
        t0 = time.perf_counter()

        def on_example(stats, first=first, t0=t0):
            if stats.violations and "n" not in first:
                first["n"] = stats.examples
                first["t"] = time.perf_counter() - t0

        def should_stop(first=first, t0=t0):
            return "n" in first or time.perf_counter() - t0 > time_cap

        if seed is not None:
            reseed_forked_worker(seed)
        stats = run_property(prop, max_examples=cap, settings_kwargs={"database": None},
                             should_stop=should_stop, on_example=on_example)
        row = {"hypothesis": hypothesis.__version__, "profile": profile, "canary": prop.id,
               "ci_budget": budget, "seed": seed, "first_violation": first.get("n"),
               "examples_run": stats.examples, "seconds_to_first": round(first.get("t", -1), 2),
               "elapsed": round(time.perf_counter() - t0, 2)}
        print(json.dumps(row), flush=True)
