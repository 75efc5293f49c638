"""Named attack/defense pipelines: which formulation and which backends solve P1'' and P3.

A :class:`Pipeline` is a name, the attack and defense functions and whether the property
suite checks it; :func:`run_attack` and :func:`run_defense` run the attack (P1'') and the
defense (P3) through it and return :class:`~rdverify.pipelines.attack.Attack` /
:class:`~rdverify.pipelines.defense.Defense`.  Every pipeline verifies its answers
(feasibility, KKT residuals, duality gap) through :mod:`rdverify.solvers` and raises
:class:`~rdverify.core.errors.SolverError` otherwise, so the property suite can iterate over
:data:`CHECKED` and treat the pipelines as interchangeable.

    from rdverify.pipelines import PIPELINES, run_attack, run_defense
    att = run_attack("piqp+scipy", mdp, 0.1)
    dfn = run_defense("piqp+scipy", att.poisoned_mdp)
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from rdverify.core.errors import InvalidInput
from rdverify.core.mdp import MDP, resolve_target
from rdverify.core.neighbour import Neighbours, require_visited, score_gaps
from rdverify.core.occupancy import optimal_policy, state_occupancy
from rdverify.core.policy import neighbour, neighbour_pairs
from rdverify.core.tolerances import DEFAULT, TIGHT_SET_TOLERANCE, Accuracy
from rdverify.pipelines.attack import Attack, attack, check_epsilon
from rdverify.pipelines.defense import Defense, Recovered, defend, unique_target
from rdverify.pipelines.sparse import sparse_attack, sparse_defend

AttackFn = Callable[[Any, float, "np.ndarray | None", Accuracy], Attack]
DefenseFn = Callable[..., Defense]


@dataclass(frozen=True)
class Pipeline:
    """A named way of solving both problems.

    ``attack_fn(mdp, epsilon, target, accuracy) -> Attack`` and
    ``defense_fn(poisoned, epsilon_defense, epsilon_known, tolerance, accuracy, recovered) -> Defense``
    do the work; ``checked`` says whether the property suite exercises it.
    """

    name: str
    attack_backend: str
    defense_backend: str
    description: str = ""
    checked: bool = True
    attack_fn: AttackFn | None = field(default=None, repr=False, compare=False)
    defense_fn: DefenseFn | None = field(default=None, repr=False, compare=False)


def _dense_attack(backend: str) -> AttackFn:
    def run(mdp: MDP, epsilon: float, target: np.ndarray | None, accuracy: Accuracy) -> Attack:
        return attack(mdp, epsilon, target=target, backend=backend, accuracy=accuracy)

    return run


def _dense_defense(backend: str) -> DefenseFn:
    def run(poisoned: MDP, epsilon_defense: float | None, epsilon_known: float | None, tolerance: float,
            accuracy: Accuracy, recovered: Recovered | None) -> Defense:
        return defend(poisoned, epsilon_defense=epsilon_defense, epsilon_known=epsilon_known,
                      tolerance=tolerance, backend=backend, accuracy=accuracy, recovered=recovered)

    return run


def reference_neighbours(mdp: MDP, target: np.ndarray) -> Neighbours:
    """Φ by one fresh dense solve per neighbour policy (no factorisation reuse): the baseline."""
    S, A = mdp.n_states, mdp.n_actions
    target = np.asarray(target, dtype=np.int64)
    pairs = neighbour_pairs(target, A)
    mu = state_occupancy(mdp, target)
    require_visited(mu)
    psi_t = np.zeros((S, A))
    psi_t[np.arange(S), target] = mu
    delta_mu = np.empty((len(pairs), S))
    phi = np.empty((len(pairs), S * A))
    for k, (s, a) in enumerate(pairs):
        pol = neighbour(target, s, a)
        mu_k = state_occupancy(mdp, pol)
        psi_k = np.zeros((S, A))
        psi_k[np.arange(S), pol] = mu_k
        delta_mu[k] = mu_k - mu
        phi[k] = (psi_k - psi_t).ravel()
    for arr in (mu, delta_mu, phi):
        arr.setflags(write=False)
    return Neighbours(target.copy(), tuple(pairs), mu, delta_mu, phi)


def _reference_attack(mdp: MDP, epsilon: float, target: np.ndarray | None, accuracy: Accuracy) -> Attack:
    eps = check_epsilon(epsilon)
    tgt = resolve_target(mdp, target)
    att = attack(mdp, eps, tgt, backend="cvxpy", accuracy=accuracy, nb=reference_neighbours(mdp, tgt))
    return dataclasses.replace(att, backend="reference-" + att.backend)


def _reference_defense(poisoned: MDP, epsilon_defense: float | None, epsilon_known: float | None,
                       tolerance: float, accuracy: Accuracy, recovered: Recovered | None) -> Defense:
    if recovered is None:
        target = optimal_policy(poisoned)
        nb = reference_neighbours(poisoned, target)
        recovered = unique_target(target, nb, score_gaps(nb, poisoned.R), poisoned.scale)
    d = _dense_defense("cvxpy")(poisoned, epsilon_defense, epsilon_known, tolerance, accuracy, recovered)
    return dataclasses.replace(d, backend="reference-" + d.backend)


def _registry() -> dict[str, Pipeline]:
    pipelines = [
        Pipeline("piqp+scipy", "piqp", "scipy",
                 "the default: piqp for the QP, scipy-HiGHS for the LP, dense Φ",
                 attack_fn=_dense_attack("piqp"), defense_fn=_dense_defense("scipy")),
        Pipeline("cvxpy+cvxpy", "cvxpy", "cvxpy",
                 "the second pair: cvxpy (Clarabel) for both problems, dense Φ",
                 attack_fn=_dense_attack("cvxpy"), defense_fn=_dense_defense("cvxpy")),
        Pipeline("active-set", "active-set", "tight-basis",
                 "exact dense fast path: dual active-set for P1'', guessed optimal basis for P3 "
                 "(falls back to piqp / HiGHS when a guess is not optimal)",
                 attack_fn=_dense_attack("active-set"), defense_fn=_dense_defense("tight-basis")),
        Pipeline("sparse", "sparse-piqp", "sparse-scipy",
                 "sparse advantage-form formulation (never forms Φ): piqp sparse for P1'', "
                 "guessed basis / HiGHS / piqp on sparse matrices for P3; accepts SparseMDP",
                 attack_fn=sparse_attack, defense_fn=sparse_defend),
        Pipeline("reference", "cvxpy", "cvxpy",
                 "the paper's Table 1 approach, kept only as a baseline: one fresh linear solve per "
                 "neighbour to build Φ, cvxpy (Clarabel) for both problems",
                 checked=False, attack_fn=_reference_attack, defense_fn=_reference_defense),
    ]
    return {p.name: p for p in pipelines}


PIPELINES: dict[str, Pipeline] = _registry()
CHECKED: tuple[str, ...] = tuple(name for name, p in PIPELINES.items() if p.checked)
"""The built-in pipelines the property suite iterates over (see :func:`checked_pipelines`)."""


def register_pipeline(pipeline: Pipeline) -> Pipeline:
    """Add a pipeline (``CONTRIBUTING.md``: adding a pipeline); a checked one joins the suite."""
    if pipeline.name in PIPELINES:
        raise ValueError(f"pipeline '{pipeline.name}' is already registered")
    if pipeline.attack_fn is None or pipeline.defense_fn is None:
        raise ValueError(f"pipeline '{pipeline.name}' needs an attack_fn and a defense_fn")
    PIPELINES[pipeline.name] = pipeline
    return pipeline


def checked_pipelines() -> tuple[str, ...]:
    """Every registered pipeline the property suite checks, the built-in ones first."""
    return tuple(name for name, p in PIPELINES.items() if p.checked)


def get_pipeline(pipeline: str | Pipeline) -> Pipeline:
    """The pipeline of that name, or :class:`InvalidInput` naming the choices."""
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
    mdp: Any,
    epsilon: float,
    target: np.ndarray | None = None,
    accuracy: Accuracy = DEFAULT,
) -> Attack:
    """R̂ = A(R̄, π†, ε) through the pipeline's attack (verified, or SolverError)."""
    p = get_pipeline(pipeline)
    assert p.attack_fn is not None
    return p.attack_fn(mdp, epsilon, target, accuracy)


def run_defense(
    pipeline: str | Pipeline,
    poisoned_mdp: Any,
    epsilon_defense: float | None = math.inf,
    epsilon_known: float | None = None,
    tolerance: float = TIGHT_SET_TOLERANCE,
    accuracy: Accuracy = DEFAULT,
    recovered: Recovered | None = None,
) -> Defense:
    """πD of P2a/P2b through the pipeline's defense (verified, or SolverError)."""
    p = get_pipeline(pipeline)
    assert p.defense_fn is not None
    return p.defense_fn(poisoned_mdp, epsilon_defense, epsilon_known, tolerance, accuracy, recovered)


__all__ = ["CHECKED", "PIPELINES", "Pipeline", "checked_pipelines", "get_pipeline", "register_pipeline",
           "run_attack", "run_defense"]
