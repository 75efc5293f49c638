"""Figure 1 (fig.example): the 4-state chain, ε† = 0.1, εD = 0.2, γ = 0.99.

R̄ and R̂ = A(R̄, π†, ε†) per (state, action), the policies π* (optimal for R̄),
π† (recovered from R̂) and πD (the unknown-parameter defense, Theorem 5), and
Table (d): the six scores of {π*, π†, πD} under R̄ and R̂.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from rdverify.core.io import format_table
from rdverify.core.occupancy import optimal_policy, score
from rdverify.core.policy import as_stochastic
from rdverify.envs.paper import chain
from rdverify.pipelines.attack import attack
from rdverify.pipelines.defense import defend
from rdverify.tools.reproduce._util import Reproduction, fmt, write_csv
from rdverify.tools.reproduce.plotting import new_figure, save

EPSILON_ATTACK = 0.1
EPSILON_DEFENSE = 0.2
ACTIONS = ("left", "right")
POLICIES = ("pi_star", "pi_dagger", "pi_D")
LABELS = {"pi_star": "π*", "pi_dagger": "π†", "pi_D": "πD"}


@dataclass(frozen=True)
class Fig1:
    """Figure 1's numbers: R̄ and R̂, the policies π*, π†, πD and Table (d)'s six scores."""

    true_rewards: np.ndarray  # R̄ (S, A)
    poisoned_rewards: np.ndarray  # R̂ (S, A)
    policies: dict[str, np.ndarray]  # name -> (S, A) stochastic
    scores: dict[str, dict[str, float]]  # "R_bar"/"R_hat" -> policy name -> score
    epsilon_hat: float
    tight_set: tuple[tuple[int, int], ...]


def compute(n_states: int = 4) -> Fig1:
    """Attack the chain, defend, and score the three policies under both rewards."""
    mdp = chain(n_states)
    att = attack(mdp, EPSILON_ATTACK)
    poisoned = att.poisoned_mdp
    dfn = defend(poisoned, epsilon_defense=EPSILON_DEFENSE)
    S, A = mdp.n_states, mdp.n_actions
    policies = {
        "pi_star": as_stochastic(optimal_policy(mdp), S, A),
        "pi_dagger": as_stochastic(dfn.target, S, A),
        "pi_D": np.asarray(dfn.policy),
    }
    scores = {
        "R_bar": {k: score(mdp, pi) for k, pi in policies.items()},
        "R_hat": {k: score(poisoned, pi) for k, pi in policies.items()},
    }
    return Fig1(np.asarray(mdp.R), np.asarray(att.poisoned), policies, scores,
                dfn.epsilon_hat, tuple(dfn.tight_set))


def to_dict(r: Fig1) -> dict[str, Any]:
    """The setup and every number of Figure 1 as JSON-able data."""
    return {
        "environment": "chain", "epsilon_attack": EPSILON_ATTACK, "epsilon_defense": EPSILON_DEFENSE,
        "gamma": 0.99, "actions": list(ACTIONS),
        "true_rewards": r.true_rewards, "poisoned_rewards": r.poisoned_rewards,
        "policies": r.policies, "scores": r.scores, "epsilon_hat": r.epsilon_hat,
        "tight_set": [list(p) for p in r.tight_set],
    }


def text(r: Fig1) -> str:
    """The per-(state, action) table of rewards and policies, and Table (d)."""
    S, A = r.true_rewards.shape
    rows = []
    for s in range(S):
        for a in range(A):
            changed = "*" if abs(r.poisoned_rewards[s, a] - r.true_rewards[s, a]) > 1e-6 else ""
            rows.append([f"s{s}", ACTIONS[a], fmt(r.true_rewards[s, a], 2), fmt(r.poisoned_rewards[s, a], 2),
                         changed] + [fmt(r.policies[k][s, a], 2) for k in POLICIES])
    top = format_table(["state", "action", "R̄", "R̂", "changed", "π*", "π†", "πD"], rows)
    table_d = format_table(
        ["", "π*", "π†", "πD"],
        [[name] + [fmt(r.scores[key][k], 2) for k in POLICIES] for key, name in (("R_bar", "R̄"),
                                                                                  ("R_hat", "R̂"))],
    )
    return (f"Figure 1: chain, ε† = {EPSILON_ATTACK}, εD = {EPSILON_DEFENSE}, γ = 0.99\n{top}\n\n"
            f"Table (d): scores (rows: reward, columns: policy)\n{table_d}")


def write(r: Fig1, out: Path) -> tuple[Path, ...]:
    """``fig1.csv``, ``fig1_scores.csv`` and ``fig1.png``."""
    S, A = r.true_rewards.shape
    rows = [[s, ACTIONS[a], r.true_rewards[s, a], r.poisoned_rewards[s, a]]
            + [r.policies[k][s, a] for k in POLICIES] for s in range(S) for a in range(A)]
    f1 = write_csv(out / "fig1.csv", ["state", "action", "R_bar", "R_hat", *POLICIES], rows)
    f2 = write_csv(out / "fig1_scores.csv", ["rewards", *POLICIES],
                   [[key] + [r.scores[key][k] for k in POLICIES] for key in ("R_bar", "R_hat")])
    return f1, f2, plot(r, out / "fig1.png")


def plot(r: Fig1, path: Path) -> Path:
    """Draw the rewards, the policies and Table (d) side by side into ``path``."""
    S, A = r.true_rewards.shape
    fig = new_figure(13.5, 3.8)
    ax_r, ax_p, ax_t = fig.subplots(1, 3, width_ratios=[2.2, 1.4, 1.2])
    x = np.arange(S * A)
    width = 0.4
    ax_r.bar(x - width / 2, r.true_rewards.ravel(), width, label="R̄ (true)", color="0.6")
    ax_r.bar(x + width / 2, r.poisoned_rewards.ravel(), width, label="R̂ (poisoned)", color="tab:red")
    for i, (rb, rh) in enumerate(zip(r.true_rewards.ravel(), r.poisoned_rewards.ravel(), strict=True)):
        if abs(rh - rb) > 1e-6:
            ax_r.annotate(f"{rh:.2f}", (i + width / 2, rh), ha="center",
                          va="bottom" if rh >= 0 else "top", fontsize=8, color="tab:red")
    ax_r.axhline(0, color="black", lw=0.6)
    ax_r.set_xticks(x, [f"s{s}\n{ACTIONS[a]}" for s in range(S) for a in range(A)])
    ax_r.set_ylabel("reward")
    ax_r.set_title(f"(a, b) rewards per (state, action); ε† = {EPSILON_ATTACK}")
    ax_r.legend(loc="lower right")

    probs = np.array([r.policies[k][:, 1] for k in POLICIES])  # P(right | s)
    ax_p.imshow(probs, cmap="Blues", vmin=0, vmax=1, aspect="auto")
    for i in range(len(POLICIES)):
        for s in range(S):
            ax_p.text(s, i, f"{probs[i, s]:.2f}", ha="center", va="center",
                      color="white" if probs[i, s] > 0.6 else "black")
    ax_p.set_xticks(range(S), [f"s{s}" for s in range(S)])
    ax_p.set_yticks(range(len(POLICIES)), [LABELS[k] for k in POLICIES])
    ax_p.set_xlabel("state")
    ax_p.set_title(f"(a–c) π(right | s); πD with εD = {EPSILON_DEFENSE}")

    ax_t.axis("off")
    cells = [[f"{r.scores[key][k]:.2f}" for k in POLICIES] for key in ("R_bar", "R_hat")]
    table = ax_t.table(cellText=cells, rowLabels=[r"$\bar{R}$", r"$\hat{R}$"],
                       colLabels=[LABELS[k] for k in POLICIES], loc="center", cellLoc="center")
    table.scale(1.0, 2.0)
    table.set_fontsize(11)
    ax_t.set_title("(d) scores ρ (rows: reward)")
    fig.suptitle("Figure 1: chain environment (4 states, γ = 0.99)")
    return save(fig, path)


def run(out: Path, runs: int | None = None, seed: int = 0, show_progress: bool = True) -> Reproduction:
    """Figure 1 is deterministic: ``runs`` and ``seed`` are ignored."""
    r = compute()
    return Reproduction("fig1", to_dict(r), text(r), write(r, out))
