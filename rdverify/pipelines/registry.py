"""Named attack/defense pipelines: which backend solves the attack QP and which the defense LP.

A :class:`Pipeline` is a pair of backends with a name; :func:`run_attack` and
:func:`run_defense` run the attack (P1'') and the defense (P3) through it and
return the core's :class:`~rdverify.pipelines.attack.Attack` / :class:`~rdverify.pipelines.defense.Defense`
types.  Every pipeline verifies its own answers (feasibility, KKT residuals,
objective/duality gap) with the core's tolerances and raises
:class:`~rdverify.core.errors.SolverError` otherwise, so the property suite can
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

from rdverify.core.errors import InvalidInput
from rdverify.core.mdp import MDP
from rdverify.core.tolerances import DEFAULT, TIGHT_SET_TOLERANCE, Accuracy
from rdverify.pipelines.attack import Attack, attack
from rdverify.pipelines.defense import Defense, Recovered, defend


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


def _active_set_attack(mdp: MDP, epsilon: float, target, accuracy: Accuracy) -> Attack:
    """P1'' by the dual active-set method (exact), verified like the core's backends."""
    from rdverify.core.mdp import check_target
    from rdverify.core.neighbour import neighbours
    from rdverify.pipelines.attack import attack_problem, check_epsilon
    from rdverify.solvers.activeset import solve_qp_active_set
    from rdverify.solvers.certification import verify_qp

    eps = check_epsilon(epsilon)
    if target is None:
        if mdp.target is None:
            raise InvalidInput("no target policy given and the MDP carries none")
        tgt = mdp.target
    else:
        tgt = check_target(target, mdp.n_states, mdp.n_actions)
    nb = neighbours(mdp, tgt)
    problem = attack_problem(mdp, nb, eps)
    sol = verify_qp(problem, solve_qp_active_set(problem, accuracy), accuracy)
    return Attack(
        mdp=mdp, target=np.array(tgt, dtype=np.int64), epsilon=eps,
        poisoned=sol.x.reshape(mdp.n_states, mdp.n_actions), duals=np.maximum(sol.z, 0.0), nb=nb,
        backend=sol.backend, status=sol.status, residuals=sol.residuals, solve_time=sol.solve_time,
    )


def _defense_setup(poisoned: MDP, epsilon_defense, epsilon_known, tolerance, recovered):
    """Steps 1–4 of the defense (mode, ε, Θ^ε), exactly as :func:`rdverify.pipelines.defense.defend`."""
    from rdverify.pipelines.defense import defense_mode, recover_target, tight_set_for

    mode, eps_d, eps_known, tol = defense_mode(epsilon_defense, epsilon_known, tolerance)
    rec = recover_target(poisoned) if recovered is None else recovered
    epsilon, rows = tight_set_for(rec, mode, eps_d, eps_known, tol)
    return mode, eps_d, tol, rec, epsilon, rows


def _tight_basis_defense(poisoned, epsilon_defense, epsilon_known, tolerance, accuracy, recovered):
    """P3 from the guessed optimal basis (every Γ of Θ active), verified; HiGHS if the guess fails."""
    from rdverify.core.occupancy import policy_from_occupancy
    from rdverify.pipelines.defense import defense_problem
    from rdverify.solvers.activeset import solve_lp_tight_basis
    from rdverify.solvers.certification import verify_lp

    mode, eps_d, tol, rec, epsilon, rows = _defense_setup(
        poisoned, epsilon_defense, epsilon_known, tolerance, recovered
    )
    S, A = poisoned.n_states, poisoned.n_actions
    problem = defense_problem(poisoned, rec.nb, rows)
    tight_cols = np.array([s * A + a for s, a in (rec.nb.pairs[k] for k in rows)], dtype=np.int64)
    raw = solve_lp_tight_basis(problem, accuracy, S, A, rec.target, tight_cols)
    sol = verify_lp(problem, raw, accuracy)
    psi = np.maximum(sol.x, 0.0).reshape(S, A)
    return Defense(
        mdp=poisoned, recovered=rec, mode=mode, epsilon=epsilon, epsilon_defense=eps_d,
        tolerance=tol, tight_rows=rows, psi=psi, policy=policy_from_occupancy(psi),
        objective=float(np.sum(psi * poisoned.R)), backend=sol.backend, status=sol.status,
        residuals=sol.residuals, solve_time=sol.solve_time,
    )


def _extra_pipelines() -> list[Pipeline]:
    """Pipelines beyond the core's two pairs: fast dense, sparse, and the paper's reference."""
    return [
        Pipeline(
            "active-set", "active-set", "tight-basis",
            "exact dense fast path: dual active-set for P1'', guessed optimal basis for P3 "
            "(falls back to piqp / HiGHS when a guess is not optimal)",
            attack_fn=_active_set_attack, defense_fn=_tight_basis_defense,
        ),
        Pipeline(
            "sparse", "sparse-piqp", "sparse-scipy",
            "sparse advantage-form formulation (never forms Φ): piqp sparse for P1'', "
            "HiGHS on sparse matrices for P3; accepts SparseMDP",
            attack_fn=_sparse_attack, defense_fn=_sparse_defense,
        ),
        Pipeline(
            "reference", "cvxpy", "cvxpy",
            "the paper's Table 1 approach, kept only as a baseline: one fresh linear solve per "
            "neighbour to build Φ, cvxpy (Clarabel) for both problems",
            checked=False, attack_fn=_reference_attack, defense_fn=_reference_defense,
        ),
    ]


def reference_neighbours(mdp: MDP, target: np.ndarray):
    """Φ by one fresh dense solve per neighbour policy (no factorisation reuse): the baseline."""
    from rdverify.core.neighbour import Neighbours, unvisited_state
    from rdverify.core.occupancy import state_occupancy
    from rdverify.core.policy import neighbour, neighbour_pairs

    S, A = mdp.n_states, mdp.n_actions
    target = np.asarray(target, dtype=np.int64)
    pairs = neighbour_pairs(target, A)
    mu = state_occupancy(mdp, target)
    state = unvisited_state(mu)
    if state is not None:
        raise InvalidInput(f"state {state} is never visited by the target policy: the attack is infeasible")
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


def _reference_attack(mdp: MDP, epsilon: float, target, accuracy: Accuracy) -> Attack:
    from rdverify.core.mdp import check_target
    from rdverify.pipelines.attack import attack_problem, check_epsilon
    from rdverify.solvers import solve_qp

    eps = check_epsilon(epsilon)
    tgt = mdp.target if target is None else check_target(target, mdp.n_states, mdp.n_actions)
    if tgt is None:
        raise InvalidInput("no target policy given and the MDP carries none")
    nb = reference_neighbours(mdp, tgt)
    sol = solve_qp(attack_problem(mdp, nb, eps), "cvxpy", accuracy)
    return Attack(
        mdp=mdp, target=np.array(tgt, dtype=np.int64), epsilon=eps,
        poisoned=sol.x.reshape(mdp.n_states, mdp.n_actions), duals=np.maximum(sol.z, 0.0), nb=nb,
        backend="reference-" + sol.backend, status=sol.status, residuals=sol.residuals,
        solve_time=sol.solve_time,
    )


def _reference_defense(poisoned, epsilon_defense, epsilon_known, tolerance, accuracy, recovered):
    from rdverify.core.neighbour import score_gaps
    from rdverify.core.occupancy import optimal_policy
    from rdverify.core.tolerances import UNIQUE_OPTIMUM_TOLERANCE

    if recovered is None:
        target = optimal_policy(poisoned)
        nb = reference_neighbours(poisoned, target)
        gaps = score_gaps(nb, poisoned.R)
        eps_hat = float(np.min(gaps))
        if not eps_hat > UNIQUE_OPTIMUM_TOLERANCE * poisoned.scale:
            raise InvalidInput("the poisoned rewards have no uniquely optimal policy")
        recovered = Recovered(target, nb, gaps, eps_hat)
    d = _core_defense("cvxpy")(poisoned, epsilon_defense, epsilon_known, tolerance, accuracy, recovered)
    import dataclasses

    return dataclasses.replace(d, backend="reference-" + d.backend)


def _sparse_attack(mdp, epsilon, target, accuracy):
    from rdverify.pipelines.sparse import sparse_attack

    return sparse_attack(mdp, epsilon, target=target, accuracy=accuracy)


def _sparse_defense(poisoned, epsilon_defense, epsilon_known, tolerance, accuracy, recovered):
    from rdverify.pipelines.sparse import sparse_defend

    return sparse_defend(poisoned, epsilon_defense, epsilon_known, tolerance, accuracy, recovered)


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
