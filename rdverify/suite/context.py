"""The per-example context a property checks against: one pipeline, one accuracy, cached solves.

``ctx.attack()`` and ``ctx.defense()`` run the docs/design.md arrows
Case → Attack → Defense through the context's pipeline (or another one, for
differential checks) and memoise them, so a property that needs R̂ twice
solves the QP once.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from rdverify.core.mdp import MDP
from rdverify.core.tolerances import DEFAULT, Accuracy, score_tolerance
from rdverify.pipelines import run_attack, run_defense
from rdverify.pipelines.attack import Attack
from rdverify.pipelines.defense import Defense
from rdverify.suite.case import Case


def _key(*parts: Any) -> tuple[Any, ...]:
    out: list[Any] = []
    for p in parts:
        if isinstance(p, np.ndarray):
            out.append((p.shape, p.tobytes()))
        elif isinstance(p, MDP):
            out.append((id(p.P), p.R.tobytes(), p.gamma, None if p.target is None else p.target.tobytes()))
        else:
            out.append(p)
    return tuple(out)


@dataclass
class Context:
    """One example's checks on one pipeline at one solver accuracy, with memoised solves."""

    case: Case
    pipeline: str
    accuracy: Accuracy = DEFAULT
    _attacks: dict[tuple[Any, ...], Attack] = field(default_factory=dict, repr=False)
    _defenses: dict[tuple[Any, ...], Defense] = field(default_factory=dict, repr=False)

    @property
    def claim_tol(self) -> float:
        """Tolerance for a claim's inequality at this problem's scale (rdverify.core.tolerances)."""
        return self.accuracy.claim(self.case.mdp.scale + self.case.epsilon)

    def score_tol(self, R: np.ndarray, answers: int = 1) -> float:
        """Tolerance of a score (or score difference) under the rewards R, in the units of R's
        range (``rdverify.core.tolerances.score_tolerance``), times the number of independently
        computed ``answers`` compared (2 for two answers of the same quantity: triangle
        inequality).  Capped by :attr:`claim_tol`, the reward-scale tolerance it replaces, so that
        no check is looser than before (issue 15)."""
        return min(answers * score_tolerance(self.accuracy, R), self.claim_tol)

    def attack(
        self,
        rewards: np.ndarray | None = None,
        epsilon: float | None = None,
        pipeline: str | None = None,
    ) -> Attack:
        """A(R, π†, ε) for R = R̄ (default) or the given rewards."""
        mdp = self.case.mdp if rewards is None else self.case.mdp.with_rewards(rewards)
        eps = self.case.epsilon if epsilon is None else epsilon
        pipe = pipeline or self.pipeline
        key = (pipe, _key(mdp.R), eps)
        if key not in self._attacks:
            self._attacks[key] = run_attack(pipe, mdp, eps, accuracy=self.accuracy)
        return self._attacks[key]

    def defense(
        self,
        poisoned: MDP | None = None,
        known: bool = False,
        epsilon_defense: float | None = None,
        tolerance: float | None = None,
        pipeline: str | None = None,
    ) -> Defense:
        """πD for M̂ (default: the attack of this case) in known (ε = ε†) or unknown (εD) mode."""
        pipe = pipeline or self.pipeline
        mdp = self.attack(pipeline=pipe).poisoned_mdp if poisoned is None else poisoned
        tol = self.case.tolerance if tolerance is None else tolerance
        eps_d = self.case.epsilon_defense if epsilon_defense is None else epsilon_defense
        key = (pipe, _key(mdp.R), known, eps_d if not known else self.case.epsilon, tol)
        if key not in self._defenses:
            if known:
                d = run_defense(pipe, mdp, epsilon_known=self.case.epsilon, tolerance=tol,
                                accuracy=self.accuracy)
            else:
                d = run_defense(pipe, mdp, epsilon_defense=eps_d if eps_d is not None else math.inf,
                                tolerance=tol, accuracy=self.accuracy)
            self._defenses[key] = d
        return self._defenses[key]

    def computed_attacks(self) -> list[tuple[str, Attack]]:
        """Every attack solved so far, as (pipeline, result), in the order they were solved."""
        return [(key[0], att) for key, att in self._attacks.items()]

    def computed_defenses(self) -> list[tuple[str, Defense]]:
        """Every defense solved so far, as (pipeline, result), in the order they were solved."""
        return [(key[0], dfn) for key, dfn in self._defenses.items()]
