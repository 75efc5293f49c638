"""Smallest slack of each bound seen in a hunt (docs/power.md): python scripts/slack_hunt.py SECONDS ID..."""
import dataclasses
import json
import math
import sys
import time

from rdverify.suite import profiles
from rdverify.suite.property import get_property
from rdverify.suite.runner import run_property

profiles.select("hunt")
seconds = float(sys.argv[1])
for pid in sys.argv[2:]:
    prop = get_property(pid)
    seen = {"min": math.inf, "examples": 0}

    def check(case, ctx, _check=prop.check, seen=seen, pid=pid):
        out = _check(case, ctx)
        v = out.values
        slacks = [x for k, x in v.items() if k.startswith(("slack[", "margin[Δ^πD ≤ bound", "margin[Δ̂ ≤"))
                  and ": slack ≤" not in k]
        if "relative_slack" in v:
            slacks.append(v["relative_slack"])
        elif pid.startswith("lemma6") and out.precondition_met and v["beta_mu"] > 0:
            slacks.append((v["beta_mu"] - v["mu_min"] * v["mu_difference"]) / v["beta_mu"])  # relative
        if out.precondition_met and slacks:
            seen["min"] = min(seen["min"], min(float(s) for s in slacks))
            seen["examples"] += 1
        return out

    end = time.perf_counter() + seconds
    stats = run_property(dataclasses.replace(prop, check=check), time_budget=seconds,
                         should_stop=lambda end=end: time.perf_counter() > end)
    print(json.dumps({"property": pid, "examples": stats.examples, "checked": seen["examples"],
                      "smallest_slack": seen["min"], "violations": stats.violations}), flush=True)
