"""The attack A(R̄, π†, ε†): problem P1'' (Section 2; KKT characterisation, Lemma 7).

    min ½‖R − R̄‖²   s.t.   Φ R ≤ −ε·1

(P1' with the squared norm, which has the same unique minimiser).  The duals λ
(aligned with Φ's rows) give R̄ − R̂ = Φᵀλ, λ ≥ 0, λ_k = 0 off the tight set.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from rdverify.core.errors import InvalidInput
from rdverify.core.mdp import MDP, check_target
from rdverify.core.neighbour import Neighbours, neighbours
from rdverify.core.tolerances import DEFAULT, Accuracy
from rdverify.solvers import QuadraticProgram, Solution, solve_qp


def check_epsilon(epsilon: object, what: str = "epsilon") -> float:
    try:
        eps = float(epsilon)  # type: ignore[arg-type]
    except (TypeError, ValueError) as exc:
        raise InvalidInput(f"{what} must be a number, got {epsilon!r}") from exc
    if not np.isfinite(eps) or eps <= 0:
        raise InvalidInput(f"{what} must be positive and finite, got {epsilon}")
    return eps


@dataclass(frozen=True)
class Attack:
    """The attack's result: poisoned rewards R̂ and the solver's verified certificate."""

    mdp: MDP  # the true MDP M̄ (rewards R̄)
    target: np.ndarray
    epsilon: float
    poisoned: np.ndarray  # R̂, (S, A)
    duals: np.ndarray  # λ, aligned with nb.pairs
    nb: Neighbours
    backend: str
    status: str
    residuals: dict[str, float] = field(default_factory=dict)
    solve_time: float = 0.0

    @property
    def distance(self) -> float:
        """‖R̂ − R̄‖₂."""
        return float(np.linalg.norm(self.poisoned - self.mdp.R))

    @property
    def poisoned_mdp(self) -> MDP:
        """M̂: the same MDP with rewards R̂, target kept."""
        if type(self.mdp) is MDP and np.array_equal(self.mdp.target, self.target):
            return self.mdp._with_validated_rewards(self.poisoned)  # P, σ already validated
        return MDP(self.mdp.P, self.poisoned, self.mdp.sigma, self.mdp.gamma, self.target,
                   self.mdp.name)

    def active_pairs(self, accuracy: Accuracy = DEFAULT) -> list[tuple[int, int]]:
        """The pairs with λ > 0 beyond solver accuracy (complementary slackness)."""
        tol = accuracy.verify(self.mdp.scale)
        return [p for p, lam in zip(self.nb.pairs, self.duals, strict=True) if lam > tol]


def attack_problem(mdp: MDP, nb: Neighbours, epsilon: float) -> QuadraticProgram:
    n = mdp.n_states * mdp.n_actions
    return QuadraticProgram(
        P=np.eye(n),
        q=-mdp.R.ravel(),
        G=np.asarray(nb.phi),
        h=-epsilon * np.ones(len(nb.pairs)),
        scale=mdp.scale + epsilon,
    )


def attack(
    mdp: MDP,
    epsilon: float,
    target: np.ndarray | None = None,
    backend: str = "piqp",
    accuracy: Accuracy = DEFAULT,
    **options,
) -> Attack:
    """R̂ = A(R̄, π†, ε) for the MDP's true rewards.  Raises SolverError if not verified."""
    eps = check_epsilon(epsilon)
    if target is None:
        if mdp.target is None:
            raise InvalidInput("no target policy given and the MDP carries none")
        tgt = mdp.target
    else:
        tgt = check_target(target, mdp.n_states, mdp.n_actions)
    nb = neighbours(mdp, tgt)
    problem = attack_problem(mdp, nb, eps)
    sol: Solution = solve_qp(problem, backend, accuracy, **options)
    return Attack(
        mdp=mdp,
        target=np.array(tgt, dtype=np.int64),
        epsilon=eps,
        poisoned=sol.x.reshape(mdp.n_states, mdp.n_actions),
        duals=np.maximum(sol.z, 0.0),
        nb=nb,
        backend=sol.backend,
        status=sol.status,
        residuals=sol.residuals,
        solve_time=sol.solve_time,
    )
