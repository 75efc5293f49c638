"""Figure 2 (fig.heatmap): ρ̄^{πD} over a grid of (ε†, εD) in the navigation and grid-world environments.

The paper does not print its grid.  Ours: ε† ∈ {0.1, 0.2, …, 1.0} (rows) and
εD ∈ {0.1, 0.2, …, 1.0, ∞} (columns), so every ε† has columns with εD below,
equal to and above it.  The attack is solved once per ε†, and π†, ε̂ are
recovered once per ε†; the defense (Theorem 5, unknown parameter) once per cell.
For comparison ρ̄^{π†} (the attacker's target, fixed per environment) and ρ̄^{π*}.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from rdverify.core.io import format_table
from rdverify.core.mdp import MDP, resolve_target
from rdverify.core.occupancy import optimal_score, score
from rdverify.envs.paper import gridworld, navigation
from rdverify.pipelines.attack import attack
from rdverify.pipelines.defense import defend, recover_target
from rdverify.tools.reproduce._util import Reproduction, fmt, progress, write_csv
from rdverify.tools.reproduce.plotting import inf_label, new_figure, save

EPSILON_ATTACK: tuple[float, ...] = tuple(round(0.1 * i, 1) for i in range(1, 11))
EPSILON_DEFENSE: tuple[float, ...] = EPSILON_ATTACK + (math.inf,)
ENVIRONMENTS = {"navigation": navigation, "gridworld": gridworld}


@dataclass(frozen=True)
class Heatmap:
    """One environment's grid; matrices are (len(ε†), len(εD))."""

    env: str
    epsilon_attack: tuple[float, ...]
    epsilon_defense: tuple[float, ...]
    rho_bar_target: float  # ρ̄^{π†}
    rho_bar_optimal: float  # ρ̄^{π*}
    rho_bar_defense: np.ndarray  # ρ̄^{πD}
    rho_hat_defense: np.ndarray  # ρ̂^{πD} (the LP objective)
    defense_is_target: np.ndarray  # bool: πD = π† (max |πD − π†| ≤ 1e-6)
    target_recovered: np.ndarray  # bool per ε†: the π† recovered from R̂ is the attacker's


def _no_tick() -> None:
    pass


def heatmap(mdp: MDP, epsilon_attack: Sequence[float] = EPSILON_ATTACK,
            epsilon_defense: Sequence[float] = EPSILON_DEFENSE,
            tick: Callable[[], None] = _no_tick) -> Heatmap:
    """ρ̄^{πD} for every (ε†, εD) of the grid (the unknown-parameter defense, Theorem 5)."""
    S = mdp.n_states
    target = resolve_target(mdp)
    onehot = np.zeros((S, mdp.n_actions))
    onehot[np.arange(S), target] = 1.0
    shape = (len(epsilon_attack), len(epsilon_defense))
    rho_bar, rho_hat = np.zeros(shape), np.zeros(shape)
    is_target = np.zeros(shape, dtype=bool)
    recovered_ok = np.zeros(len(epsilon_attack), dtype=bool)
    for i, ea in enumerate(epsilon_attack):
        poisoned = attack(mdp, ea).poisoned_mdp
        rec = recover_target(poisoned)
        recovered_ok[i] = bool(np.array_equal(rec.target, target))
        for j, ed in enumerate(epsilon_defense):
            dfn = defend(poisoned, epsilon_defense=ed, recovered=rec)
            rho_bar[i, j] = score(mdp, dfn.policy)
            rho_hat[i, j] = dfn.objective
            is_target[i, j] = bool(np.max(np.abs(dfn.policy - onehot)) <= 1e-6)
            tick()
    return Heatmap(mdp.name, tuple(epsilon_attack), tuple(epsilon_defense), score(mdp, target),
                   optimal_score(mdp), rho_bar, rho_hat, is_target, recovered_ok)


def compute(envs: Sequence[str] = tuple(ENVIRONMENTS), epsilon_attack: Sequence[float] = EPSILON_ATTACK,
            epsilon_defense: Sequence[float] = EPSILON_DEFENSE, show_progress: bool = True
            ) -> dict[str, Heatmap]:
    """The heatmap of each named environment (navigation and grid world by default)."""
    tick = progress(len(envs) * len(epsilon_attack) * len(epsilon_defense), "fig2", show_progress)
    return {name: heatmap(ENVIRONMENTS[name](), epsilon_attack, epsilon_defense, tick) for name in envs}


def to_dict(maps: dict[str, Heatmap]) -> dict[str, Any]:
    """The grid and every environment's matrices as JSON-able data."""
    first = next(iter(maps.values()))
    return {
        "grid": {"epsilon_attack": first.epsilon_attack, "epsilon_defense": first.epsilon_defense},
        "environments": {
            name: {
                "rho_bar_target": h.rho_bar_target, "rho_bar_optimal": h.rho_bar_optimal,
                "rho_bar_defense": h.rho_bar_defense, "rho_hat_defense": h.rho_hat_defense,
                "defense_is_target": h.defense_is_target, "target_recovered": h.target_recovered,
            }
            for name, h in maps.items()
        },
    }


def text(maps: dict[str, Heatmap]) -> str:
    """One ρ̄^{πD} table per environment (rows ε†, columns εD)."""
    parts = []
    for name, h in maps.items():
        rows = [[f"{ea:g}"] + [fmt(v, 3) for v in h.rho_bar_defense[i]]
                for i, ea in enumerate(h.epsilon_attack)]
        parts.append(
            f"Figure 2, {name}: ρ̄^πD (rows ε†, columns εD); ρ̄^π† = {fmt(h.rho_bar_target, 2)}, "
            f"ρ̄^π* = {fmt(h.rho_bar_optimal, 2)}\n"
            + format_table(["ε† \\ εD"] + [inf_label(e) for e in h.epsilon_defense], rows)
        )
    return "\n\n".join(parts)


def write(maps: dict[str, Heatmap], out: Path) -> tuple[Path, ...]:
    """``fig2.csv`` (one row per environment and cell) and ``fig2.png``."""
    rows = []
    for name, h in maps.items():
        for i, ea in enumerate(h.epsilon_attack):
            for j, ed in enumerate(h.epsilon_defense):
                rows.append([name, ea, ed, h.rho_bar_defense[i, j], h.rho_hat_defense[i, j],
                             int(h.defense_is_target[i, j]), h.rho_bar_target, h.rho_bar_optimal])
    header = ["env", "epsilon_attack", "epsilon_defense", "rho_bar_D", "rho_hat_D", "pi_D_is_target",
              "rho_bar_target", "rho_bar_optimal"]
    return write_csv(out / "fig2.csv", header, rows), plot(maps, out / "fig2.png")


def plot(maps: dict[str, Heatmap], path: Path) -> Path:
    """Draw one heatmap per environment, coloured from ρ̄^{π†} to ρ̄^{π*}, into ``path``."""
    fig = new_figure(6.2 * len(maps), 5.2)
    axes = np.atleast_1d(fig.subplots(1, len(maps)))
    for ax, (name, h) in zip(axes, maps.items(), strict=True):
        im = ax.imshow(h.rho_bar_defense, origin="lower", cmap="viridis", aspect="auto",
                       vmin=h.rho_bar_target, vmax=h.rho_bar_optimal)
        for i in range(len(h.epsilon_attack)):
            for j in range(len(h.epsilon_defense)):
                v = h.rho_bar_defense[i, j]
                mid = (h.rho_bar_target + h.rho_bar_optimal) / 2
                ax.text(j, i, f"{v:.2f}", ha="center", va="center", fontsize=6.5,
                        color="black" if v > mid else "white")
        ax.set_xticks(range(len(h.epsilon_defense)), [inf_label(e) for e in h.epsilon_defense])
        ax.set_yticks(range(len(h.epsilon_attack)), [f"{e:g}" for e in h.epsilon_attack])
        ax.set_xlabel("defense parameter εD")
        ax.set_ylabel("attack parameter ε†")
        ax.set_title(f"{name}: ρ̄ of πD\n"
                     f"(ρ̄ of π† = {h.rho_bar_target:.2f}, ρ̄ of π* = {h.rho_bar_optimal:.2f})")
        bar = fig.colorbar(im, ax=ax)
        bar.set_label("ρ̄ of πD (scale runs from ρ̄ of π† to ρ̄ of π*)")
    fig.suptitle("Figure 2: score of the defense policy under the true rewards R̄")
    return save(fig, path)


def run(out: Path, runs: int | None = None, seed: int = 0, show_progress: bool = True) -> Reproduction:
    """Figure 2 is deterministic: ``runs`` and ``seed`` are ignored."""
    maps = compute(show_progress=show_progress)
    return Reproduction("fig2", to_dict(maps), text(maps), write(maps, out))
