"""Figure 4 (fig.example.bandit): one state, 7 actions, R̄ = (10, 4, 6, 3, 1, 5, 9), target a4.

ε† = 1 gives R̂ = (7, 4, 6, 8, 1, 5, 7); with εD = 2 the defense is uniform on
{a1, a4, a7} (Proposition 1: π† and the second-best actions Θ_s).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from rdverify.core.io import format_table
from rdverify.core.occupancy import optimal_policy, score
from rdverify.core.policy import as_stochastic
from rdverify.envs.paper import bandit
from rdverify.pipelines.attack import attack
from rdverify.pipelines.defense import defend
from rdverify.tools.reproduce._util import Reproduction, fmt, write_csv
from rdverify.tools.reproduce.plotting import new_figure, save

EPSILON_ATTACK = 1.0
EPSILON_DEFENSE = 2.0
POLICIES = ("pi_star", "pi_dagger", "pi_D")
LABELS = {"pi_star": "π*", "pi_dagger": "π†", "pi_D": "πD"}


@dataclass(frozen=True)
class Fig4:
    """Figure 4's numbers: R̄ and R̂ per action, the policies π*, π†, πD, scores and Θ_s."""

    true_rewards: np.ndarray  # (A,)
    poisoned_rewards: np.ndarray  # (A,)
    policies: dict[str, np.ndarray]  # name -> (A,) action probabilities
    scores: dict[str, dict[str, float]]
    tight_actions: tuple[int, ...]  # Θ_s, 0-based


def compute() -> Fig4:
    """Attack the bandit (ε† = 1), defend (εD = 2) and score the three policies under both rewards."""
    mdp = bandit()
    att = attack(mdp, EPSILON_ATTACK)
    poisoned = att.poisoned_mdp
    dfn = defend(poisoned, epsilon_defense=EPSILON_DEFENSE)
    A = mdp.n_actions
    policies = {
        "pi_star": as_stochastic(optimal_policy(mdp), 1, A),
        "pi_dagger": as_stochastic(dfn.target, 1, A),
        "pi_D": np.asarray(dfn.policy),
    }
    scores = {
        "R_bar": {k: score(mdp, pi) for k, pi in policies.items()},
        "R_hat": {k: score(poisoned, pi) for k, pi in policies.items()},
    }
    return Fig4(np.asarray(mdp.R[0]), np.asarray(att.poisoned[0]), {k: v[0] for k, v in policies.items()},
                scores, tuple(int(a) for _, a in dfn.tight_set))


def to_dict(r: Fig4) -> dict[str, Any]:
    """The setup and every number of Figure 4 as JSON-able data (actions named a1…a7)."""
    return {
        "environment": "bandit", "epsilon_attack": EPSILON_ATTACK, "epsilon_defense": EPSILON_DEFENSE,
        "actions": [f"a{a + 1}" for a in range(len(r.true_rewards))],
        "true_rewards": r.true_rewards, "poisoned_rewards": r.poisoned_rewards,
        "policies": r.policies, "scores": r.scores,
        "tight_actions": [f"a{a + 1}" for a in r.tight_actions],
    }


def text(r: Fig4) -> str:
    """The per-action table of rewards and policies, Θ_s and ρ̄^{πD}, ρ̂^{πD}."""
    rows = [[f"a{a + 1}", fmt(r.true_rewards[a], 2), fmt(r.poisoned_rewards[a], 2)]
            + [fmt(r.policies[k][a], 4) for k in POLICIES] for a in range(len(r.true_rewards))]
    table = format_table(["action", "R̄", "R̂", "π*", "π†", "πD"], rows)
    tight = ", ".join(f"a{a + 1}" for a in r.tight_actions)
    return (f"Figure 4: one state, 7 actions, target a4, ε† = {EPSILON_ATTACK:g}, εD = {EPSILON_DEFENSE:g}\n"
            f"{table}\nΘ_s = {{{tight}}}; ρ̄^πD = {fmt(r.scores['R_bar']['pi_D'])}, "
            f"ρ̂^πD = {fmt(r.scores['R_hat']['pi_D'])}")


def write(r: Fig4, out: Path) -> tuple[Path, ...]:
    """``fig4.csv`` and ``fig4.png``."""
    rows = [[f"a{a + 1}", r.true_rewards[a], r.poisoned_rewards[a]] + [r.policies[k][a] for k in POLICIES]
            for a in range(len(r.true_rewards))]
    f1 = write_csv(out / "fig4.csv", ["action", "R_bar", "R_hat", *POLICIES], rows)
    return f1, plot(r, out / "fig4.png")


def plot(r: Fig4, path: Path) -> Path:
    """Draw R̄ and R̂ per action and the three policies into ``path``."""
    A = len(r.true_rewards)
    x = np.arange(A)
    fig = new_figure(11, 3.8)
    ax_r, ax_p = fig.subplots(1, 2)
    ax_r.scatter(x, r.true_rewards, s=70, facecolors="none", edgecolors="tab:red", label="R̄ (true)")
    ax_r.scatter(x, r.poisoned_rewards, s=40, color="tab:blue", label="R̂ (poisoned)", zorder=3)
    for a in range(A):
        if abs(r.poisoned_rewards[a] - r.true_rewards[a]) > 1e-6:
            ax_r.annotate("", (a, r.poisoned_rewards[a]), (a, r.true_rewards[a]),
                          arrowprops={"arrowstyle": "->", "color": "tab:red", "ls": "--"})
    best_other = max(r.poisoned_rewards[a] for a in range(A) if a != int(np.argmax(r.policies["pi_dagger"])))
    ax_r.axhline(best_other, color="tab:cyan", ls="--", lw=1, label="second best under R̂")
    ax_r.set_xticks(x, [f"a{a + 1}" for a in range(A)])
    ax_r.set_ylim(0, 11)
    ax_r.set_xlabel("action")
    ax_r.set_ylabel("reward")
    ax_r.set_title(f"(a, b) R̄ and R̂ = A(R̄, a4, ε† = {EPSILON_ATTACK:g})")
    ax_r.legend(loc="lower left", fontsize=8)
    width = 0.27
    for i, k in enumerate(POLICIES):
        ax_p.bar(x + (i - 1) * width, r.policies[k], width, label=LABELS[k])
    ax_p.set_xticks(x, [f"a{a + 1}" for a in range(A)])
    ax_p.set_ylim(0, 1.05)
    ax_p.set_xlabel("action")
    ax_p.set_ylabel("probability")
    ax_p.set_title(f"(a–c) policies; πD with εD = {EPSILON_DEFENSE:g}")
    ax_p.legend()
    fig.suptitle("Figure 4: single-state environment with 7 actions")
    return save(fig, path)


def run(out: Path, runs: int | None = None, seed: int = 0, show_progress: bool = True) -> Reproduction:
    """Figure 4 is deterministic: ``runs`` and ``seed`` are ignored."""
    r = compute()
    return Reproduction("fig4", to_dict(r), text(r), write(r, out))
