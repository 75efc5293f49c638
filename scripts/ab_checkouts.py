"""A/B of two checkouts' CPU time on the chain, as paired runs (docs/benchmarks.md,
"2026-12-17 (fourth)").

python scripts/ab_checkouts.py BASE_CHECKOUT NEW_CHECKOUT [PAIRS] [S] [PIPELINE]

Runs scripts/pipeline_cpu_time.py (this checkout's copy) once per checkout and pair, with the
checkout first on PYTHONPATH, pinned to the last CPU, alternating which checkout goes first
(ABBA), PAIRS times (default 10).  Prints each run's total (attack + defense CPU time, ms), the
two medians and the median, min and max of the pairs' ratios NEW / BASE: a paired ratio, so that
a change of the machine's speed between pairs (a shared machine's can be twofold) cancels.
"""

from __future__ import annotations

import os
import re
import statistics
import subprocess
import sys
from pathlib import Path

TIMER = Path(__file__).with_name("pipeline_cpu_time.py")


def total_ms(checkout: str, args: list[str]) -> float:
    env = dict(os.environ, PYTHONPATH=checkout)
    cpu = max(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None
    pin = (lambda: os.sched_setaffinity(0, {cpu})) if cpu is not None else None
    out = subprocess.run([sys.executable, str(TIMER), *args], env=env, capture_output=True, text=True,
                         check=True, cwd="/", preexec_fn=pin).stdout
    match = re.search(r"total ([0-9.]+) ms", out)
    if match is None:
        raise SystemExit(f"unexpected output from {TIMER.name}: {out!r}")
    return float(match.group(1))


def main(base: str, new: str, pairs: int, args: list[str]) -> None:
    runs: dict[str, list[float]] = {"base": [], "new": []}
    ratios = []
    for i in range(pairs):
        order = [("base", base), ("new", new)] if i % 2 == 0 else [("new", new), ("base", base)]
        got = {name: total_ms(path, args) for name, path in order}
        for name in ("base", "new"):
            runs[name].append(got[name])
        ratios.append(got["new"] / got["base"])
        print(f"pair {i + 1}: base {got['base']:.3f} ms, new {got['new']:.3f} ms, ratio {ratios[-1]:.3f}")
    print(f"base median {statistics.median(runs['base']):.3f} ms, new median "
          f"{statistics.median(runs['new']):.3f} ms; ratio new/base: median {statistics.median(ratios):.3f} "
          f"(min {min(ratios):.3f}, max {max(ratios):.3f}) over {pairs} pairs")


if __name__ == "__main__":
    if len(sys.argv) < 3:
        raise SystemExit(__doc__)
    main(sys.argv[1], sys.argv[2], int(sys.argv[3]) if len(sys.argv) > 3 else 10, sys.argv[4:])
