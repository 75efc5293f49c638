"""The per-example context a property checks against: one pipeline, one accuracy, cached solves.

``ctx.attack()`` and ``ctx.defense()`` run the docs/design.md arrows
Case → Attack → Defense through the context's pipeline (or another one, for
differential checks) and memoise them, so a property that needs R̂ twice
solves the QP once.  Inside one property run, a :class:`Solved` store shares the verified
answers of the suite's own pipelines between examples whose input is the same, byte for byte
(the same MDP, target, ε and accuracy): a property's examples often differ only in what the
attack or defense does not read (εD, the tolerance, the claim's extras).
"""

from __future__ import annotations

import math
from collections import OrderedDict
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from rdverify.core.mdp import MDP
from rdverify.core.tolerances import DEFAULT, Accuracy, score_tolerance
from rdverify.pipelines import get_pipeline, run_attack, run_defense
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


def _content(mdp: MDP) -> tuple[Any, ...]:
    """An MDP's whole input to a pipeline, by value: P, R, σ, γ and the target."""
    target = None if mdp.target is None else mdp.target.tobytes()
    return (mdp.P.shape, mdp.P.tobytes(), mdp.R.tobytes(), mdp.sigma.tobytes(), mdp.gamma, target)


def defend(pipe: str, mdp: Any, known: bool, eps: float, tol: float, accuracy: Accuracy) -> Defense:
    """πD of M̂ = ``mdp``: P2a with ε = ``eps`` = ε† (``known``), else P2b with εD = ``eps``."""
    if known:
        return run_defense(pipe, mdp, epsilon_known=eps, tolerance=tol, accuracy=accuracy)
    return run_defense(pipe, mdp, epsilon_defense=eps, tolerance=tol, accuracy=accuracy)


def _frozen(*arrays: Any) -> None:
    for a in arrays:
        if isinstance(a, np.ndarray):
            a.flags.writeable = False


@dataclass
class Solved:
    """The verified attacks and defenses of one property run, keyed by their exact input.

    Only the suite's own (``checked``) pipelines are shared, whose answer is a function of the
    input; an implementation under test is asked every time.  A shared answer's arrays are made
    read-only, and it is handed out with the asking example's own MDP object.  Failures
    (SolverError) are not kept: the same input is solved again.  At most ``kept`` answers of each
    kind, least recently used first out.
    """

    kept: int = 512
    attacks: OrderedDict[tuple[Any, ...], Attack] = field(default_factory=OrderedDict, repr=False)
    defenses: OrderedDict[tuple[Any, ...], Defense] = field(default_factory=OrderedDict, repr=False)
    hits: int = 0

    def _shared(self, pipe: str, mdp: Any) -> bool:
        return type(mdp) is MDP and get_pipeline(pipe).checked

    def _get(self, store: OrderedDict[tuple[Any, ...], Any], key: tuple[Any, ...]) -> Any:
        found = store.get(key)
        if found is not None:
            store.move_to_end(key)
            self.hits += 1
        return found

    def _put(self, store: OrderedDict[tuple[Any, ...], Any], key: tuple[Any, ...], value: Any) -> None:
        store[key] = value
        if len(store) > self.kept:
            store.popitem(last=False)

    def attack(self, pipe: str, mdp: MDP, eps: float, accuracy: Accuracy) -> Attack:
        """``run_attack(pipe, mdp, eps)``, or the answer to the same input earlier in the run."""
        if not self._shared(pipe, mdp):
            return run_attack(pipe, mdp, eps, accuracy=accuracy)
        key = (pipe, _content(mdp), eps, accuracy)
        att = self._get(self.attacks, key)
        if att is None:
            att = run_attack(pipe, mdp, eps, accuracy=accuracy)
            _frozen(att.poisoned, att.duals)
            self._put(self.attacks, key, att)
        return att if att.mdp is mdp else replace(att, mdp=mdp)

    def defense(self, pipe: str, mdp: MDP, known: bool, eps: float, tol: float,
                accuracy: Accuracy) -> Defense:
        """:func:`defend`, or the answer to the same input earlier in the run."""
        if not self._shared(pipe, mdp):
            return defend(pipe, mdp, known, eps, tol, accuracy)
        key = (pipe, _content(mdp), known, eps, tol, accuracy)
        dfn = self._get(self.defenses, key)
        if dfn is None:
            dfn = defend(pipe, mdp, known, eps, tol, accuracy)
            _frozen(dfn.tight_rows, dfn.psi, dfn.policy)
            self._put(self.defenses, key, dfn)
        return dfn if dfn.mdp is mdp else replace(dfn, mdp=mdp)


@dataclass
class Context:
    """One example's checks on one pipeline at one solver accuracy, with memoised solves."""

    case: Case
    pipeline: str
    accuracy: Accuracy = DEFAULT
    solved: Solved | None = None  # the run's shared answers (None: solve every input here)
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
            if self.solved is not None:
                self._attacks[key] = self.solved.attack(pipe, mdp, eps, self.accuracy)
            else:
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
            eps = self.case.epsilon if known else (eps_d if eps_d is not None else math.inf)
            if self.solved is not None:
                self._defenses[key] = self.solved.defense(pipe, mdp, known, eps, tol, self.accuracy)
            else:
                self._defenses[key] = defend(pipe, mdp, known, eps, tol, self.accuracy)
        return self._defenses[key]

    def computed_attacks(self) -> list[tuple[str, Attack]]:
        """Every attack solved so far, as (pipeline, result), in the order they were solved."""
        return [(key[0], att) for key, att in self._attacks.items()]

    def computed_defenses(self) -> list[tuple[str, Defense]]:
        """Every defense solved so far, as (pipeline, result), in the order they were solved."""
        return [(key[0], dfn) for key, dfn in self._defenses.items()]
