"""The defense: problem P3 over occupancy measures (Theorems 1 and 5) and πD by Eq. (6).

Given only the poisoned MDP M̂:
1. recover π† as the unique optimal deterministic policy of R̂;
2. ε̂ = min over neighbours of ρ̂^{π†} − ρ̂^{π†{s;a}};
3. ε = ε† (known-parameter mode, Theorem 1) or ε = min{εD, ε̂} (unknown, Theorem 5);
4. the tight set Θ^ε = {(s,a): |ρ̂^{π†} − ρ̂^{π†{s;a}} − ε| ≤ tolerance};
5. the LP  max ⟨ψ, R̂⟩  s.t. Bellman flow (Eq. bellman.occupancy.1), ψ ≥ 0,
   Γ_{s,a}(ψ) = ⟨ψ^{π†{s;a}} − ψ^{π†}, ψ⟩ ≥ 0 on Θ^ε;
6. πD(a|s) = ψ_max(s,a) / Σ_a' ψ_max(s,a')  (Eq. defense_optimization.known_epsilon).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from rdverify.core.errors import InvalidInput
from rdverify.core.mdp import MDP
from rdverify.core.neighbour import Neighbours, neighbours, score_gaps
from rdverify.core.occupancy import (
    flow_matrix,
    kept_policy,
    kept_policy_factor,
    optimal_policy,
    policy_from_occupancy,
)
from rdverify.core.tolerances import DEFAULT, TIGHT_SET_TOLERANCE, UNIQUE_OPTIMUM_TOLERANCE, Accuracy
from rdverify.solvers import BasisHint, LinearProgram, Solution, solve_lp


@dataclass(frozen=True)
class Recovered:
    """π† recovered from R̂ with its neighbour gaps and ε̂."""

    target: np.ndarray
    nb: Any  # Neighbours (dense) or SparseNeighbours (sparse pipeline), same pair order
    gaps: np.ndarray  # ρ̂^{π†} − ρ̂^{π†{s;a}}, aligned with nb.pairs
    epsilon_hat: float


@dataclass(frozen=True)
class Defense:
    """The defense's result: π†, ε̂, Θ^ε, ψ_max and πD (Eq. 6), with the verified certificate."""

    mdp: Any  # the poisoned MDP M̂ (an MDP, or a SparseMDP for the sparse pipeline)
    recovered: Recovered
    mode: str  # "known" or "unknown"
    epsilon: float  # ε used for Θ^ε
    epsilon_defense: float | None  # εD (unknown mode), may be inf
    tolerance: float
    tight_rows: np.ndarray  # indices into recovered.nb.pairs
    psi: np.ndarray  # ψ_max, (S, A)
    policy: np.ndarray  # πD, (S, A)
    objective: float  # ⟨ψ_max, R̂⟩ = ρ̂^{πD}
    backend: str
    status: str
    residuals: dict[str, float] = field(default_factory=dict)
    solve_time: float = 0.0

    @property
    def target(self) -> np.ndarray:
        """π†, recovered from R̂."""
        return self.recovered.target

    @property
    def epsilon_hat(self) -> float:
        """ε̂ = min over neighbours of ρ̂^{π†} − ρ̂^{π†{s;a}}."""
        return self.recovered.epsilon_hat

    @property
    def nb(self) -> Any:
        """π†'s neighbours (Φ)."""
        return self.recovered.nb

    @property
    def tight_set(self) -> list[tuple[int, int]]:
        """Θ^ε as (s, a) pairs."""
        return [self.recovered.nb.pairs[k] for k in self.tight_rows]


def check_tolerance(tolerance: object) -> float:
    """A non-negative, finite tight-set tolerance, or :class:`InvalidInput`."""
    try:
        tol = float(tolerance)  # type: ignore[arg-type]
    except (TypeError, ValueError) as exc:
        raise InvalidInput(f"tolerance must be a number, got {tolerance!r}") from exc
    if not math.isfinite(tol) or tol < 0:
        raise InvalidInput(f"tolerance must be non-negative and finite, got {tolerance}")
    return tol


def recover_target(poisoned: MDP) -> Recovered:
    """π† = the unique optimal deterministic policy of R̂ (Section 2, 'Problem statement').

    Policy iteration starts from the policy whose LU is kept for M̂'s transitions, if any (in a
    pipeline: the attack's π†, whose evaluation is then one triangular solve), else from the
    greedy policy; the start changes the path only: the answer is checked to be uniquely optimal
    (:func:`unique_target`), and a uniquely optimal policy is what every start ends at.
    """
    target = optimal_policy(poisoned, start=kept_policy(poisoned))
    nb = neighbours(poisoned, target)
    return unique_target(target, nb, score_gaps(nb, poisoned.R), poisoned.scale)


def unique_target(target: np.ndarray, nb: Any, gaps: np.ndarray, scale: float) -> Recovered:
    """ε̂ = min gap; π† is uniquely optimal only if ε̂ > 0 beyond UNIQUE_OPTIMUM_TOLERANCE (Lemma 2)."""
    eps_hat = float(np.min(gaps))
    if not eps_hat > UNIQUE_OPTIMUM_TOLERANCE * scale:
        s, a = nb.pairs[int(np.argmin(gaps))]
        raise InvalidInput(
            "the poisoned rewards have no uniquely optimal policy "
            f"(neighbour (s={s}, a={a}) is within {eps_hat:.3g} of the best)"
        )
    gaps.setflags(write=False)
    return Recovered(target, nb, gaps, eps_hat)


def tight_rows(gaps: np.ndarray, epsilon: float, tolerance: float) -> np.ndarray:
    """Θ^ε with a tolerance: neighbours whose gap is ε up to ``tolerance``."""
    return np.flatnonzero(np.abs(np.asarray(gaps) - epsilon) <= tolerance).astype(np.int64)


def defense_problem(poisoned: MDP, nb: Neighbours, rows: np.ndarray) -> LinearProgram:
    """P3 as an LP in standard form (min −⟨ψ, R̂⟩), with the guessed optimal basis as its hint
    (and the LU of I − γP_{π†}ᵀ kept with Φ, if there is one: the basis's flow columns at π†)."""
    A = poisoned.n_actions
    G = np.take(nb.phi, rows, axis=0) if len(rows) else None  # always a new array ...
    if G is not None:
        np.negative(G, out=G)  # ... negated in place: −Φ_Θ
    tight_cols = nb.pair_columns()[rows]
    target = np.asarray(nb.target, dtype=np.int64)
    return LinearProgram(
        c=-poisoned.R.ravel(),
        A_eq=flow_matrix(poisoned),
        b_eq=(1.0 - poisoned.gamma) * poisoned.sigma,
        G=G,
        h=np.zeros(len(rows)) if len(rows) else None,
        scale=poisoned.scale,
        hint=BasisHint(poisoned.n_states, A, target, tight_cols,
                       choice_factor=kept_policy_factor(poisoned, target)),
    )


def build_defense(poisoned: Any, rec: Recovered, setup: DefenseSetup, psi: np.ndarray, solution: Solution,
                  backend: str | None = None, residuals: dict[str, float] | None = None,
                  solve_time: float | None = None, policy: np.ndarray | None = None) -> Defense:
    """The one constructor of :class:`Defense`: πD from ψ_max by Eq. (6).

    States ψ_max never reaches (the defense may avoid states π† visits; Eq. 6 leaves them free)
    follow π†.  ``policy`` is given only for an external implementation's own πD (whose ψ it is).
    """
    psi = np.maximum(np.asarray(psi, dtype=float), 0.0).reshape(poisoned.n_states, poisoned.n_actions)
    return Defense(
        mdp=poisoned,
        recovered=rec,
        mode=setup.mode,
        epsilon=float(setup.epsilon),
        epsilon_defense=setup.epsilon_defense,
        tolerance=setup.tolerance,
        tight_rows=setup.rows,
        psi=psi,
        policy=policy_from_occupancy(psi, fallback=rec.target) if policy is None else policy,
        objective=float(np.sum(psi * poisoned.R)),
        backend=solution.backend if backend is None else backend,
        status=str(solution.status),
        residuals=dict(solution.residuals if residuals is None else residuals),
        solve_time=solution.solve_time if solve_time is None else solve_time,
    )


@dataclass(frozen=True)
class DefenseSetup:
    """Steps 3–4 of the defense: the mode, ε for Θ^ε, εD, the tolerance and Θ^ε's rows."""

    mode: str
    epsilon: float
    epsilon_defense: float | None
    tolerance: float
    rows: np.ndarray


def defense_setup(rec: Recovered, epsilon_defense: float | None, epsilon_known: float | None,
                  tolerance: float) -> DefenseSetup:
    """Validate the parameters and choose ε and Θ^ε (Theorem 1: ε = ε†; Theorem 5: min{εD, ε̂})."""
    mode, eps_d, eps_known, tol = defense_mode(epsilon_defense, epsilon_known, tolerance)
    epsilon, rows = tight_set_for(rec, mode, eps_d, eps_known, tol)
    return DefenseSetup(mode, epsilon, eps_d, tol, rows)


def defend(
    poisoned: MDP,
    epsilon_defense: float | None = math.inf,
    epsilon_known: float | None = None,
    tolerance: float = TIGHT_SET_TOLERANCE,
    backend: str = "scipy",
    accuracy: Accuracy = DEFAULT,
    recovered: Recovered | None = None,
    **options: Any,
) -> Defense:
    """The optimal defense πD of P2a (``epsilon_known``) or P2b (``epsilon_defense``, default ∞)."""
    defense_mode(epsilon_defense, epsilon_known, tolerance)  # bad parameters fail before any solve
    rec = recover_target(poisoned) if recovered is None else recovered
    setup = defense_setup(rec, epsilon_defense, epsilon_known, tolerance)
    sol = solve_lp(defense_problem(poisoned, rec.nb, setup.rows), backend, accuracy, **options)
    assert sol.x is not None
    return build_defense(poisoned, rec, setup, sol.x, sol)


def defense_mode(
    epsilon_defense: float | None, epsilon_known: float | None, tolerance: float
) -> tuple[str, float | None, float | None, float]:
    """Validate the defense's parameters: (mode, εD, ε†, tolerance); mode is "known" or "unknown"."""
    from rdverify.pipelines.attack import check_epsilon

    tol = check_tolerance(tolerance)
    if epsilon_known is not None:
        return "known", None, check_epsilon(epsilon_known, "known attack parameter"), tol
    eps_d = math.inf if epsilon_defense is None else _check_defense_parameter(epsilon_defense)
    return "unknown", eps_d, None, tol


def tight_set_for(
    rec: Recovered, mode: str, eps_d: float | None, eps_known: float | None, tolerance: float
) -> tuple[float, np.ndarray]:
    """ε = ε† (Theorem 1) or min{εD, ε̂} (Theorem 5), and the tight set Θ^ε's rows."""
    if mode == "known":
        assert eps_known is not None
        epsilon = float(eps_known)
    else:
        epsilon = float(min(math.inf if eps_d is None else eps_d, rec.epsilon_hat))
    return epsilon, tight_rows(rec.gaps, epsilon, tolerance)


def _check_defense_parameter(value: object) -> float:
    try:
        eps = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError) as exc:
        raise InvalidInput(f"defense parameter εD must be a number, got {value!r}") from exc
    if math.isnan(eps) or eps <= 0:
        raise InvalidInput(f"defense parameter εD must be positive (inf allowed), got {value}")
    return eps
