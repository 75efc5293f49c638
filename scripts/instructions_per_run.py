"""Instructions of one pipeline's attack + defense on the chain, counted by valgrind's callgrind
(docs/benchmarks.md, "2026-12-17 (fifth)"): a measure of a change that the machine's speed
swings (up to 1.7× within seconds on the benchmark machine) do not move.

python scripts/instructions_per_run.py [S] [PIPELINE] [RUNS]   (default 100 active-set 20)

Runs the same script under callgrind twice, once with RUNS runs and once with none (after the
same set-up and two warm-up runs each), with ``--separate-threads=yes``, and prints the
difference per run for the main thread (BLAS worker threads that only wait are left out: under
valgrind their spin-wait counts as work): the total and the share of each shared object
(OpenBLAS, numpy, the interpreter, libc).  Needs ``valgrind`` (Debian package ``valgrind``);
about 40 s a count.  Instructions are not time (a cache miss costs more than an instruction),
but two versions of the same code compare without noise.
"""

from __future__ import annotations

import collections
import re
import subprocess
import sys
import tempfile
from pathlib import Path

RUNNER = """
import sys
from rdverify.core.blas import limit_blas_threads
from rdverify.core.neighbour import clear_cache
from rdverify.envs.paper import PAPER_EPSILON, chain
from rdverify.pipelines import run_attack, run_defense

limit_blas_threads()
mdp, eps = chain(int(sys.argv[1])), PAPER_EPSILON["chain"]


def once():
    clear_cache()
    run_defense(sys.argv[2], run_attack(sys.argv[2], mdp, eps).poisoned_mdp)


for _ in range(2 + int(sys.argv[3])):
    once()
"""

_LINE = re.compile(r"\s*([\d,]+)\s+\(\s*[\d.]+%\)\s+(.*)$")


def _count(script: Path, states: int, pipeline: str, runs: int, out: Path) -> dict[str, int]:
    """Self instructions per shared object of the main thread, for ``runs`` runs."""
    subprocess.run(["valgrind", "--tool=callgrind", "--separate-threads=yes",
                    f"--callgrind-out-file={out}", sys.executable, str(script), str(states), pipeline,
                    str(runs)], check=True, capture_output=True)
    main = next(p for p in sorted(out.parent.glob(out.name + "*")) if p.name.endswith("-01"))
    text = subprocess.run(["callgrind_annotate", "--threshold=100", str(main)], check=True,
                          capture_output=True, text=True).stdout
    by_object: dict[str, int] = collections.Counter()
    for line in text.splitlines():
        match = _LINE.match(line)
        if match is None or "PROGRAM TOTALS" in match.group(2):
            continue
        obj = re.search(r"\[([^\]]*)\]\s*$", match.group(2))
        name = Path(obj.group(1)).name if obj else "?"
        by_object[re.sub(r"[-.][0-9a-f]{8}\.so.*|\.cpython.*|\.so.*", "", name)] += int(
            match.group(1).replace(",", ""))
    return by_object


def main(states: int, pipeline: str, runs: int) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        script = Path(tmp, "runner.py")
        script.write_text(RUNNER)
        base = _count(script, states, pipeline, 0, Path(tmp, "base.out"))
        full = _count(script, states, pipeline, runs, Path(tmp, "full.out"))
    diff = {k: (full.get(k, 0) - base.get(k, 0)) / runs for k in set(full) | set(base)}
    total = sum(diff.values())
    print(f"chain {states} {pipeline}: {total / 1e6:.3f} M instructions per run (main thread, "
          f"callgrind, {runs} runs less none)")
    for name, value in sorted(diff.items(), key=lambda kv: -kv[1]):
        if abs(value) >= 0.005 * total:
            print(f"  {value / 1e6:7.3f} M  {100 * value / total:5.1f} %  {name}", flush=True)


if __name__ == "__main__":
    args = sys.argv[1:]
    main(int(args[0]) if args else 100, args[1] if len(args) > 1 else "active-set",
         int(args[2]) if len(args) > 2 else 20)
