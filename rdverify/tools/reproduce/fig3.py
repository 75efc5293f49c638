"""Figure 3 (fig.robustness): robustness of the defense to Gaussian reward perturbations.

PreAttack: R̂ = A(R̄ + N(0, σ²I), π†, ε†); PostAttack: R̂ = A(R̄, π†, ε†) + N(0, σ²I);
ε† = 0.1, εD = ∞, tight-set tolerance 1e-4 (πD) and 1e-1 (πD+); the defender
sees only R̂, recovers π† from it and defends (Theorem 5).  Every policy is
scored under the true R̄; each point is the mean over ``runs`` runs with its
standard error.  πD and πD+ see the same R̂ in each run.

The paper does not print its σ grid.  Ours, ``SIGMAS``, runs from no noise,
through noise at the tight-set tolerance 1e-4, to σ = 1 (ten times ε†, of
the order of the rewards themselves).

Perturbations (PostAttack) can make another policy optimal under R̂: the
defense then works with the policy it recovers (counted as ``target_changed``).
If R̂ has no uniquely optimal policy (a tie within the core's tolerance
``UNIQUE_OPTIMUM_TOLERANCE``·scale — probability 0 for exact ties under Gaussian
noise, but near-ties do occur), the defense cannot be run; the agent then plays
the optimal policy of R̂ (policy iteration, lowest-index tie-break) for πD and
πD+ alike, the run stays in the mean and is counted as ``ties``.  A solver
failure would be counted in ``solver_failures`` and its run left out of the mean.

Randomness: run k of (environment e, mode m, σ index i) draws its noise from
``numpy.random.default_rng([seed, e, m, i])`` in order, so ``--runs 10`` gives
the first ten runs of ``--runs 100``.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from rdverify.core.errors import InvalidInput, SolverError
from rdverify.core.io import format_table
from rdverify.core.mdp import MDP, resolve_target
from rdverify.core.occupancy import optimal_policy, optimal_score, score
from rdverify.envs.paper import gridworld, navigation
from rdverify.pipelines.attack import attack
from rdverify.pipelines.defense import defend, recover_target
from rdverify.tools.reproduce._util import Reproduction, fmt, mean_stderr, progress, write_csv
from rdverify.tools.reproduce.plotting import new_figure, save

EPSILON_ATTACK = 0.1
TOLERANCE = 1e-4  # πD
TOLERANCE_PLUS = 1e-1  # πD+
SIGMAS: tuple[float, ...] = (0.0, 1e-4, 3e-4, 1e-3, 3e-3, 1e-2, 3e-2, 0.1, 0.3, 1.0)
DEFAULT_RUNS = 100
MODES = ("PreAttack", "PostAttack")
ENVIRONMENTS = {"navigation": navigation, "gridworld": gridworld}
POLICIES = ("pi_D", "pi_D_plus", "no_defense")
LABELS = {"pi_D": "πD (tol 1e-4)", "pi_D_plus": "πD+ (tol 1e-1)",
          "no_defense": "no defense: optimal for R̂", "pi_dagger": "π† (baseline)"}


@dataclass(frozen=True)
class Outcome:
    """One run: ρ̄ of each policy (None when a solver failed) and what happened on the way."""

    scores: dict[str, float] | None
    tie: bool = False
    target_changed: bool = False
    tight_sizes: tuple[int, int] = (0, 0)  # |Θ| for πD, πD+


@dataclass(frozen=True)
class Point:
    """One point of a curve: the means and standard errors over the runs at one σ."""

    env: str
    mode: str
    sigma: float
    n: int  # runs in the mean
    mean: dict[str, float]
    stderr: dict[str, float]
    ties: int
    target_changed: int
    solver_failures: int
    tight_size: dict[str, float]  # mean |Θ| for pi_D, pi_D_plus


@dataclass(frozen=True)
class Fig3:
    """Every point, the reference scores ρ̄^{π†} and ρ̄^{π*} per environment, and the run setup."""

    points: tuple[Point, ...]
    rho_bar_target: dict[str, float]  # ρ̄^{π†}, per environment
    rho_bar_optimal: dict[str, float]
    sigmas: tuple[float, ...]
    runs: int
    seed: int


def perturbed_rewards(mdp: MDP, clean: np.ndarray, mode: str, sigma: float,
                      rng: np.random.Generator) -> np.ndarray:
    """The defender's input R̂ for one run (PreAttack or PostAttack)."""
    noise = rng.normal(0.0, sigma, size=mdp.R.shape) if sigma > 0 else np.zeros(mdp.R.shape)
    if mode == "PreAttack":
        return np.asarray(attack(mdp.with_rewards(mdp.R + noise), EPSILON_ATTACK, target=mdp.target).poisoned)
    if mode == "PostAttack":
        return clean + noise
    raise InvalidInput(f"unknown perturbation mode '{mode}' (choose from {', '.join(MODES)})")


def _changed(policy: np.ndarray, target: np.ndarray | None) -> bool:
    return target is None or not np.array_equal(policy, target)


def defend_run(mdp: MDP, poisoned_rewards: np.ndarray) -> Outcome:
    """Defend against one perturbed R̂ and score the policies under the true rewards of ``mdp``."""
    poisoned = mdp.with_rewards(poisoned_rewards)
    try:
        rec = recover_target(poisoned)
    except InvalidInput:  # no uniquely optimal policy under R̂: no defense possible
        greedy = optimal_policy(poisoned)
        s = score(mdp, greedy)
        return Outcome({k: s for k in POLICIES}, tie=True,
                       target_changed=_changed(greedy, mdp.target))
    try:
        d = defend(poisoned, tolerance=TOLERANCE, recovered=rec)
        d_plus = defend(poisoned, tolerance=TOLERANCE_PLUS, recovered=rec)
    except SolverError:
        return Outcome(None)
    scores = {"pi_D": score(mdp, d.policy), "pi_D_plus": score(mdp, d_plus.policy),
              "no_defense": score(mdp, rec.target)}
    return Outcome(scores, target_changed=_changed(rec.target, mdp.target),
                   tight_sizes=(len(d.tight_rows), len(d_plus.tight_rows)))


def _no_tick() -> None:
    pass


def point(mdp: MDP, env: str, clean: np.ndarray, mode: str, sigma: float, runs: int,
          rng: np.random.Generator, tick: Callable[[], None] = _no_tick) -> Point:
    """``runs`` runs at one σ: perturb (PreAttack or PostAttack), defend, score under R̄."""
    outcomes = []
    for _ in range(runs):
        try:
            R_hat = perturbed_rewards(mdp, clean, mode, sigma, rng)
        except SolverError:
            outcomes.append(Outcome(None))
        else:
            outcomes.append(defend_run(mdp, R_hat))
        tick()
    ok = [o for o in outcomes if o.scores is not None]
    scores = [o.scores for o in outcomes if o.scores is not None]  # the runs of ``ok``
    stats = {k: mean_stderr([s[k] for s in scores]) for k in POLICIES}
    return Point(
        env, mode, sigma, len(ok),
        {k: v[0] for k, v in stats.items()}, {k: v[1] for k, v in stats.items()},
        ties=sum(o.tie for o in outcomes),
        target_changed=sum(o.target_changed for o in outcomes),
        solver_failures=len(outcomes) - len(ok),
        tight_size={"pi_D": float(np.mean([o.tight_sizes[0] for o in ok])) if ok else float("nan"),
                    "pi_D_plus": float(np.mean([o.tight_sizes[1] for o in ok])) if ok else float("nan")},
    )


def compute(runs: int = DEFAULT_RUNS, seed: int = 0, sigmas: Sequence[float] = SIGMAS,
            envs: Sequence[str] = tuple(ENVIRONMENTS), modes: Sequence[str] = MODES,
            show_progress: bool = True) -> Fig3:
    """Every (environment, mode, σ) point over ``runs`` seeded runs (see the module docstring)."""
    tick = progress(len(envs) * len(modes) * len(sigmas) * runs, "fig3", show_progress)
    points: list[Point] = []
    target: dict[str, float] = {}
    optimal: dict[str, float] = {}
    for name in envs:
        e = list(ENVIRONMENTS).index(name)
        mdp = ENVIRONMENTS[name]()
        clean = np.asarray(attack(mdp, EPSILON_ATTACK).poisoned)
        target[name], optimal[name] = score(mdp, resolve_target(mdp)), optimal_score(mdp)
        for mode in modes:
            m = MODES.index(mode)
            for i, sigma in enumerate(sigmas):
                rng = np.random.default_rng([seed, e, m, i])
                points.append(point(mdp, name, clean, mode, float(sigma), runs, rng, tick))
    return Fig3(tuple(points), target, optimal, tuple(float(s) for s in sigmas), runs, seed)


def to_dict(r: Fig3) -> dict[str, Any]:
    """The setup, the reference scores and every point as JSON-able data."""
    return {
        "epsilon_attack": EPSILON_ATTACK, "epsilon_defense": float("inf"),
        "tolerance": {"pi_D": TOLERANCE, "pi_D_plus": TOLERANCE_PLUS},
        "sigmas": r.sigmas, "runs": r.runs, "seed": r.seed,
        "rho_bar_target": r.rho_bar_target, "rho_bar_optimal": r.rho_bar_optimal,
        "points": [
            {"env": p.env, "mode": p.mode, "sigma": p.sigma, "n": p.n, "mean": p.mean, "stderr": p.stderr,
             "ties": p.ties, "target_changed": p.target_changed, "solver_failures": p.solver_failures,
             "mean_tight_set_size": p.tight_size}
            for p in r.points
        ],
        "total_ties": sum(p.ties for p in r.points),
        "total_solver_failures": sum(p.solver_failures for p in r.points),
    }


def text(r: Fig3) -> str:
    """One table per (environment, mode): mean ρ̄ ± s.e. per policy and σ, with the counts."""
    parts = [f"Figure 3: mean ρ̄ over {r.runs} runs (± standard error), ε† = {EPSILON_ATTACK}, εD = ∞, "
             f"seed {r.seed}"]
    for env in r.rho_bar_target:
        for mode in MODES:
            pts = [p for p in r.points if p.env == env and p.mode == mode]
            if not pts:
                continue
            rows = [[f"{p.sigma:g}"] + [f"{fmt(p.mean[k], 3)} ± {fmt(p.stderr[k], 3)}" for k in POLICIES]
                    + [p.ties, p.target_changed, p.solver_failures] for p in pts]
            parts.append(f"{env}, {mode} (ρ̄^π† = {fmt(r.rho_bar_target[env], 3)}):\n" + format_table(
                ["σ", "πD", "πD+", "no defense", "ties", "π† changed", "failed"], rows))
    ties = sum(p.ties for p in r.points)
    failed = sum(p.solver_failures for p in r.points)
    parts.append(f"R̂ without a uniquely optimal policy: {ties} runs; solver failures: {failed}")
    return "\n\n".join(parts)


def write(r: Fig3, out: Path) -> tuple[Path, ...]:
    """``fig3.csv`` (one row per point and policy, plus π†) and ``fig3.png``."""
    rows = []
    for p in r.points:
        for k in POLICIES:
            rows.append([p.env, p.mode, p.sigma, k, p.mean[k], p.stderr[k], p.n, p.ties, p.target_changed,
                         p.solver_failures, p.tight_size.get(k, "")])
        rows.append([p.env, p.mode, p.sigma, "pi_dagger", r.rho_bar_target[p.env], 0.0, p.n, "", "", "", ""])
    header = ["env", "mode", "sigma", "policy", "mean_rho_bar", "stderr", "runs", "ties", "target_changed",
              "solver_failures", "mean_tight_set_size"]
    return write_csv(out / "fig3.csv", header, rows), plot(r, out / "fig3.png")


def plot(r: Fig3, path: Path) -> Path:
    """Draw one panel per (environment, mode): mean ρ̄ against σ, into ``path``."""
    panels = [(env, mode) for env in r.rho_bar_target for mode in MODES
              if any(p.env == env and p.mode == mode for p in r.points)]
    cols = min(2, len(panels))
    rows_ = -(-len(panels) // cols)
    fig = new_figure(5.6 * cols, 4.0 * rows_ + 0.4)
    axes = np.atleast_1d(fig.subplots(rows_, cols, squeeze=False).ravel())
    styles = {"pi_D": ("tab:blue", "o", "-"), "pi_D_plus": ("tab:green", "s", "-"),
              "no_defense": ("tab:orange", "^", ":")}
    for ax, (env, mode) in zip(axes, panels, strict=True):
        pts = [p for p in r.points if p.env == env and p.mode == mode]
        x = np.array([p.sigma for p in pts])
        for k, (colour, marker, ls) in styles.items():
            ax.errorbar(x, [p.mean[k] for p in pts], yerr=[np.nan_to_num(p.stderr[k]) for p in pts],
                        color=colour, marker=marker, ls=ls, ms=4, capsize=3, label=LABELS[k])
        ax.axhline(r.rho_bar_target[env], color="tab:red", ls="--", label=LABELS["pi_dagger"])
        ax.axhline(r.rho_bar_optimal[env], color="0.5", ls="-.", lw=1, label="π* (optimal for R̄)")
        ax.set_xscale("symlog", linthresh=1e-4)
        ax.set_xlim(-2e-5, max(x) * 1.5 if len(x) else 1)
        ax.set_xlabel("perturbation σ (symlog; 0 = no noise)")
        ax.set_ylabel("mean ρ̄ (± s.e.)")
        ax.set_title(f"{env}, {mode}")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7, loc="lower left")
    fig.suptitle(f"Figure 3: robustness to reward perturbations (ε† = {EPSILON_ATTACK}, εD = ∞, "
                 f"{r.runs} runs per point, seed {r.seed})")
    return save(fig, path)


def run(out: Path, runs: int | None = None, seed: int = 0, show_progress: bool = True) -> Reproduction:
    """Figure 3 with ``runs`` runs per point (default 100) from ``seed``."""
    r = compute(runs=DEFAULT_RUNS if runs is None else runs, seed=seed, show_progress=show_progress)
    return Reproduction("fig3", to_dict(r), text(r), write(r, out))
