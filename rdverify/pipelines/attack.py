"""The attack A(R̄, π†, ε†): problem P1'' (Section 2; KKT characterisation, Lemma 7).

    min ½‖R − R̄‖²   s.t.   Φ R ≤ −ε·1

(P1' with the squared norm, which has the same unique minimiser).  The duals λ
(aligned with Φ's rows) give R̄ − R̂ = Φᵀλ, λ ≥ 0, λ_k = 0 off the tight set.
:func:`build_attack` is the one place an :class:`Attack` is made, for every pipeline.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from rdverify.core.errors import InvalidInput
from rdverify.core.mdp import MDP, resolve_target
from rdverify.core.neighbour import Neighbours, neighbours
from rdverify.core.tolerances import DEFAULT, Accuracy
from rdverify.solvers import QuadraticProgram, Solution, solve_qp
from rdverify.solvers.problem import identity


def check_epsilon(epsilon: object, what: str = "epsilon") -> float:
    """A positive, finite attack parameter ε, or :class:`InvalidInput` naming ``what``."""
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

    mdp: Any  # the true MDP M̄ (rewards R̄): an MDP, or a SparseMDP for the sparse pipeline
    target: np.ndarray
    epsilon: float
    poisoned: np.ndarray  # R̂, (S, A)
    duals: np.ndarray  # λ, aligned with nb.pairs
    nb: Any  # Neighbours (dense) or SparseNeighbours (sparse pipeline)
    backend: str
    status: str
    residuals: dict[str, float] = field(default_factory=dict)
    solve_time: float = 0.0

    @property
    def distance(self) -> float:
        """‖R̂ − R̄‖₂."""
        return float(np.linalg.norm(self.poisoned - self.mdp.R))

    @property
    def poisoned_mdp(self) -> Any:
        """M̂: the same MDP with rewards R̂, target kept (sparse for a sparse M̄)."""
        if not isinstance(self.mdp, MDP):  # SparseMDP
            return self.mdp.with_rewards(self.poisoned).with_target(self.target)
        same_target = self.mdp.target is not None and np.array_equal(self.mdp.target, self.target)
        if type(self.mdp) is MDP and same_target:
            return self.mdp.with_rewards(self.poisoned)  # P, σ shared, R checked
        return MDP(self.mdp.P, self.poisoned, self.mdp.sigma, self.mdp.gamma, self.target,
                   self.mdp.name)

    def active_pairs(self, accuracy: Accuracy = DEFAULT) -> list[tuple[int, int]]:
        """The pairs with λ > 0 beyond solver accuracy (complementary slackness)."""
        tol = accuracy.verify(self.mdp.scale)
        return [p for p, lam in zip(self.nb.pairs, self.duals, strict=True) if lam > tol]


def build_attack(mdp: Any, target: np.ndarray, epsilon: float, nb: Any, solution: Solution,
                 duals: np.ndarray | None = None, backend: str | None = None,
                 residuals: dict[str, float] | None = None, solve_time: float | None = None) -> Attack:
    """The one constructor of :class:`Attack`: R̂ is the first S·A entries of the verified x.

    ``duals`` defaults to the solution's z ≥ 0 (the multipliers of Φ R ≤ −ε); a pipeline whose
    constraint rows are rescaled passes the multipliers of the original rows.
    """
    assert solution.x is not None and solution.z is not None
    S, A = mdp.n_states, mdp.n_actions
    return Attack(
        mdp=mdp,
        target=np.array(target, dtype=np.int64),
        epsilon=epsilon,
        poisoned=np.asarray(solution.x[: S * A]).reshape(S, A),
        duals=np.maximum(solution.z, 0.0) if duals is None else duals,
        nb=nb,
        backend=solution.backend if backend is None else backend,
        status=str(solution.status),
        residuals=dict(solution.residuals if residuals is None else residuals),
        solve_time=solution.solve_time if solve_time is None else solve_time,
    )


def attack_problem(mdp: MDP, nb: Neighbours, epsilon: float) -> QuadraticProgram:
    """P1'' with the dense Φ: min ½‖R‖² − ⟨R̄, R⟩ s.t. Φ R ≤ −ε."""
    n = mdp.n_states * mdp.n_actions
    return QuadraticProgram(
        P=identity(n),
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
    nb: Neighbours | None = None,
    **options: Any,
) -> Attack:
    """R̂ = A(R̄, π†, ε) for the MDP's true rewards.  Raises SolverError if not verified.

    ``nb`` (Φ for this MDP and target) may be passed in, e.g. computed another way by the
    ``reference`` pipeline; by default it comes from one LU + Sherman–Morrison.
    """
    eps = check_epsilon(epsilon)
    tgt = resolve_target(mdp, target)
    nb = neighbours(mdp, tgt) if nb is None else nb
    sol = solve_qp(attack_problem(mdp, nb, eps), backend, accuracy, **options)
    return build_attack(mdp, tgt, eps, nb, sol)
