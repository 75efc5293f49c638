"""Table 1 (tab:runtime): run times of the attack (P1'') and the defense (P2b) on the chain, 4…100 states.

ε† = 0.1, εD = 0.2 (Appendix B).  The core's two pipelines of :mod:`rdverify.pipelines`
(piqp+scipy, the default; cvxpy+cvxpy, closest to the paper's CVXPY) are timed
with wall-clock ``time.perf_counter`` around ``run_attack`` and around
``run_defense`` (which, as in the paper, includes recovering π†, ε̂ and the tight
set; both include rdverify's verification of the solver's answer).  One
untimed warm-up solve per pipeline and size comes first (imports, caches).
Mean and standard error over ``runs`` repetitions (default 10, as the paper).

``rdverify.tools.bench`` (issue 5) times the same calls, but reports medians in forked
children and defends with εD = ∞; Table 1 reports mean ± standard error with
εD = 0.2, so the timing here is a small function of its own around the same
``run_attack`` / ``run_defense`` calls.  The other pipelines (active-set,
sparse, …) are timed by ``rdverify bench``.
"""

from __future__ import annotations

import os
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rdverify.core.io import format_table
from rdverify.envs.paper import chain
from rdverify.pipelines import run_attack, run_defense
from rdverify.tools.reproduce._util import Reproduction, mean_stderr, progress, write_csv
from rdverify.tools.reproduce.plotting import new_figure, save

SIZES: tuple[int, ...] = (4, 10, 20, 30, 50, 70, 100)
EPSILON_ATTACK = 0.1
EPSILON_DEFENSE = 0.2
DEFAULT_RUNS = 10
PIPELINES: tuple[str, ...] = ("piqp+scipy", "cvxpy+cvxpy")
"""The core's two backend pairs; other pipelines of rdverify.pipelines are timed by the benchmark."""
PAPER = {4: (0.01, 0.05), 10: (0.01, 0.09), 20: (0.01, 0.17), 30: (0.02, 0.27), 50: (0.04, 0.56),
         70: (0.07, 1.02), 100: (0.13, 1.83)}
"""The paper's Table 1 means in seconds (CVXPY, a 2.4 GHz laptop), for comparison only."""


@dataclass(frozen=True)
class Timing:
    """Mean and standard error of the attack and defense times of one pipeline at one size."""

    pipeline: str
    n_states: int
    runs: int
    attack: tuple[float, float]  # mean, stderr (seconds)
    defense: tuple[float, float]


def time_once(pipeline: str, n_states: int) -> tuple[float, float]:
    """Wall-clock seconds of one attack and one defense on chain(n_states)."""
    mdp = chain(n_states)
    t0 = time.perf_counter()
    att = run_attack(pipeline, mdp, EPSILON_ATTACK)
    t1 = time.perf_counter()
    run_defense(pipeline, att.poisoned_mdp, epsilon_defense=EPSILON_DEFENSE)
    t2 = time.perf_counter()
    return t1 - t0, t2 - t1


def compute(runs: int = DEFAULT_RUNS, sizes: Sequence[int] = SIZES, pipelines: Sequence[str] = PIPELINES,
            show_progress: bool = True) -> tuple[Timing, ...]:
    """Time ``runs`` attacks and defenses per pipeline and size, after one untimed warm-up each."""
    tick = progress(len(pipelines) * len(sizes) * runs, "table1", show_progress)
    out = []
    for p in pipelines:
        for n in sizes:
            time_once(p, n)  # warm-up, not timed
            samples = []
            for _ in range(runs):
                samples.append(time_once(p, n))
                tick()
            out.append(Timing(p, n, runs, mean_stderr([a for a, _ in samples]),
                              mean_stderr([d for _, d in samples])))
    return tuple(out)


def _ms(pair: tuple[float, float]) -> str:
    mean, se = pair
    return f"{mean:.3f} s ± {1e3 * se:.1f} ms"


def to_dict(rows: tuple[Timing, ...]) -> dict[str, Any]:
    """The setup, every timing and the paper's means as JSON-able data."""
    return {
        "epsilon_attack": EPSILON_ATTACK, "epsilon_defense": EPSILON_DEFENSE, "unit": "seconds",
        "rows": [{"pipeline": t.pipeline, "n_states": t.n_states, "runs": t.runs,
                  "attack_mean": t.attack[0], "attack_stderr": t.attack[1],
                  "defense_mean": t.defense[0], "defense_stderr": t.defense[1]} for t in rows],
        "paper": {str(n): {"attack_mean": a, "defense_mean": d} for n, (a, d) in PAPER.items()},
    }


def text(rows: tuple[Timing, ...]) -> str:
    """The table of mean ± s.e. per pipeline and size, beside the paper's means."""
    body = [[t.pipeline, t.n_states, _ms(t.attack), _ms(t.defense),
             " / ".join(f"{v:.2f} s" for v in PAPER[t.n_states]) if t.n_states in PAPER else ""]
            for t in rows]
    runs = rows[0].runs if rows else 0
    return (f"Table 1: chain run times, mean ± standard error over {runs} runs (ε† = {EPSILON_ATTACK}, "
            f"εD = {EPSILON_DEFENSE})\n"
            + format_table(["pipeline", "|S|", "attack", "defense", "paper attack / defense"], body))


def write(rows: tuple[Timing, ...], out: Path) -> tuple[Path, ...]:
    """``table1.csv`` and ``table1.png``."""
    csv_rows = [[t.pipeline, t.n_states, t.runs, t.attack[0], t.attack[1], t.defense[0], t.defense[1]]
                for t in rows]
    header = ["pipeline", "n_states", "runs", "attack_mean_s", "attack_stderr_s", "defense_mean_s",
              "defense_stderr_s"]
    return write_csv(out / "table1.csv", header, csv_rows), plot(rows, out / "table1.png")


def plot(rows: tuple[Timing, ...], path: Path) -> Path:
    """Draw time against |S| (log–log) per pipeline, with the paper's means, into ``path``."""
    fig = new_figure(7.5, 4.5)
    ax = fig.subplots()
    colours = ["tab:blue", "tab:green", "tab:purple", "tab:brown"]
    for c, p in zip(colours, dict.fromkeys(t.pipeline for t in rows), strict=False):
        ts = [t for t in rows if t.pipeline == p]
        n = [t.n_states for t in ts]
        ax.errorbar(n, [t.attack[0] for t in ts], yerr=[t.attack[1] for t in ts], color=c, marker="o",
                    capsize=3, label=f"{p}: attack")
        ax.errorbar(n, [t.defense[0] for t in ts], yerr=[t.defense[1] for t in ts], color=c, marker="s",
                    ls="--", capsize=3, label=f"{p}: defense")
    sizes = sorted(PAPER)
    ax.plot(sizes, [PAPER[n][0] for n in sizes], color="0.5", marker="x", lw=1, label="paper: attack")
    ax.plot(sizes, [PAPER[n][1] for n in sizes], color="0.5", marker="+", ls="--", lw=1,
            label="paper: defense")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("number of states |S| of the chain")
    ax.set_ylabel("wall-clock time per solve (s)")
    ax.set_title(f"Table 1: run times on the chain (ε† = {EPSILON_ATTACK}, εD = {EPSILON_DEFENSE}; "
                 f"mean ± s.e. of {rows[0].runs if rows else 0})")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    return save(fig, path)


def load_average() -> float | None:
    """The 1-minute load average (timings on a shared machine depend on it), if the OS reports one."""
    try:
        return float(os.getloadavg()[0])
    except (AttributeError, OSError):
        return None


def run(out: Path, runs: int | None = None, seed: int = 0, show_progress: bool = True) -> Reproduction:
    """Timings are not random: ``seed`` is ignored.  The load average before and after is reported."""
    before = load_average()
    rows = compute(runs=DEFAULT_RUNS if runs is None else runs, show_progress=show_progress)
    after = load_average()
    data = dict(to_dict(rows), load_average={"before": before, "after": after}, cpus=os.cpu_count())
    load = "n/a" if before is None or after is None else f"{before:.1f} before, {after:.1f} after"
    summary = f"{text(rows)}\n1-minute load average: {load} ({os.cpu_count()} CPUs)"
    return Reproduction("table1", data, summary, write(rows, out))
