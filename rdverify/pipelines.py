"""Named attack/defense pipelines: which backend solves the attack QP and which the defense LP.

A :class:`Pipeline` is a pair of backends with a name; :func:`run_attack` and
:func:`run_defense` run the attack (P1'') and the defense (P3) through it and
return the core's :class:`~rdverify.attack.Attack` / :class:`~rdverify.defense.Defense`
types.  Every pipeline verifies its own answers (feasibility, KKT residuals,
objective/duality gap) with the core's tolerances and raises
:class:`~rdverify.errors.SolverError` otherwise, so the property suite can
iterate over :data:`CHECKED` and treat the pipelines as interchangeable.

    from rdverify.pipelines import PIPELINES, run_attack, run_defense
    p = PIPELINES["piqp+scipy"]
    att = run_attack(p, mdp, 0.1)
    dfn = run_defense(p, att.poisoned_mdp)
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from rdverify.attack import Attack, attack
from rdverify.defense import Defense, Recovered, defend
from rdverify.errors import InvalidInput
from rdverify.mdp import MDP
from rdverify.tolerances import DEFAULT, TIGHT_SET_TOLERANCE, Accuracy


@dataclass(frozen=True)
class Pipeline:
    """A named pair (attack backend, defense backend).

    ``attack_fn(mdp, epsilon, target, accuracy) -> Attack`` and
    ``defense_fn(poisoned, epsilon_defense, epsilon_known, tolerance, accuracy, recovered) -> Defense``
    do the work; ``checked`` says whether the property suite exercises it.
    """

    name: str
    attack_backend: str
    defense_backend: str
    description: str = ""
    checked: bool = True
    attack_fn: Callable[..., Attack] | None = field(default=None, repr=False, compare=False)
    defense_fn: Callable[..., Defense] | None = field(default=None, repr=False, compare=False)


def _core_attack(backend: str) -> Callable[..., Attack]:
    def run(mdp: MDP, epsilon: float, target, accuracy: Accuracy) -> Attack:
        return attack(mdp, epsilon, target=target, backend=backend, accuracy=accuracy)

    return run


def _core_defense(backend: str) -> Callable[..., Defense]:
    def run(poisoned, epsilon_defense, epsilon_known, tolerance, accuracy, recovered) -> Defense:
        return defend(
            poisoned,
            epsilon_defense=epsilon_defense,
            epsilon_known=epsilon_known,
            tolerance=tolerance,
            backend=backend,
            accuracy=accuracy,
            recovered=recovered,
        )

    return run


def _registry() -> dict[str, Pipeline]:
    pipelines = [
        Pipeline(
            "piqp+scipy", "piqp", "scipy",
            "the core's default: piqp for the QP, scipy-HiGHS for the LP, dense Φ",
            attack_fn=_core_attack("piqp"), defense_fn=_core_defense("scipy"),
        ),
        Pipeline(
            "cvxpy+cvxpy", "cvxpy", "cvxpy",
            "the core's second pair: cvxpy (Clarabel) for both problems, dense Φ",
            attack_fn=_core_attack("cvxpy"), defense_fn=_core_defense("cvxpy"),
        ),
    ]
    pipelines += _extra_pipelines()
    return {p.name: p for p in pipelines}


def _extra_pipelines() -> list[Pipeline]:
    """Pipelines defined outside the core (fast, sparse, reference); empty until added."""
    return []


PIPELINES: dict[str, Pipeline] = _registry()
CHECKED: tuple[str, ...] = tuple(name for name, p in PIPELINES.items() if p.checked)
"""The pipelines the property suite iterates over."""


def get_pipeline(pipeline: str | Pipeline) -> Pipeline:
    if isinstance(pipeline, Pipeline):
        return pipeline
    try:
        return PIPELINES[pipeline]
    except KeyError:
        raise InvalidInput(
            f"unknown pipeline '{pipeline}' (choose from {', '.join(PIPELINES)})"
        ) from None


def run_attack(
    pipeline: str | Pipeline,
    mdp: MDP,
    epsilon: float,
    target: np.ndarray | None = None,
    accuracy: Accuracy = DEFAULT,
) -> Attack:
    """R̂ = A(R̄, π†, ε) through the pipeline's attack backend (verified, or SolverError)."""
    p = get_pipeline(pipeline)
    assert p.attack_fn is not None
    return p.attack_fn(mdp, epsilon, target, accuracy)


def run_defense(
    pipeline: str | Pipeline,
    poisoned_mdp: MDP,
    epsilon_defense: float | None = math.inf,
    epsilon_known: float | None = None,
    tolerance: float = TIGHT_SET_TOLERANCE,
    accuracy: Accuracy = DEFAULT,
    recovered: Recovered | None = None,
) -> Defense:
    """πD of P2a/P2b through the pipeline's defense backend (verified, or SolverError)."""
    p = get_pipeline(pipeline)
    assert p.defense_fn is not None
    return p.defense_fn(poisoned_mdp, epsilon_defense, epsilon_known, tolerance, accuracy, recovered)


__all__ = ["CHECKED", "PIPELINES", "Pipeline", "get_pipeline", "run_attack", "run_defense"]
