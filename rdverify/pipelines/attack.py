"""The attack A(R̄, π†, ε†): problem P1'' (Section 2; KKT characterisation, Lemma 7).

    min ½‖R − R̄‖²   s.t.   Φ R ≤ −ε·1

(P1' with the squared norm, which has the same unique minimiser).  The duals λ
(aligned with Φ's rows) give R̄ − R̂ = Φᵀλ, λ ≥ 0, λ_k = 0 off the tight set.
:func:`build_attack` is the one place an :class:`Attack` is made, for every pipeline.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from rdverify.core.errors import InvalidInput, RdverifyError
from rdverify.core.mdp import MDP, resolve_target
from rdverify.core.neighbour import Neighbours, neighbours
from rdverify.core.occupancy import stackable
from rdverify.core.tolerances import DEFAULT, Accuracy
from rdverify.pipelines.lazy import LazyResults
from rdverify.solvers import QuadraticProgram, Solution, solve_qp
from rdverify.solvers.problem import identity


def check_epsilon(epsilon: object, what: str = "epsilon") -> float:
    """A positive, finite attack parameter ε, or :class:`InvalidInput` naming ``what``."""
    try:
        eps = float(epsilon)  # type: ignore[arg-type]
    except (TypeError, ValueError) as exc:
        raise InvalidInput(f"{what} must be a number, got {epsilon!r}") from exc
    if not math.isfinite(eps) or eps <= 0:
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
        carried = self.mdp.target
        same_target = carried is not None and carried.shape == self.target.shape and (
            carried.dtype == self.target.dtype and carried.tobytes() == self.target.tobytes())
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


def attack_scale(mdp: MDP, epsilon: float) -> float:
    """The scale the attack QP's verification tolerance is relative to: 1 + max|R̄| + ε."""
    return mdp.scale + epsilon


def attack_problem(mdp: MDP, nb: Neighbours, epsilon: float) -> QuadraticProgram:
    """P1'' with the dense Φ: min ½‖R‖² − ⟨R̄, R⟩ s.t. Φ R ≤ −ε (and ΦΦᵀ on demand)."""
    n = mdp.n_states * mdp.n_actions
    return QuadraticProgram(
        P=identity(n),
        q=-mdp.R.ravel(),
        G=np.asarray(nb.phi),
        h=-epsilon * np.ones(len(nb.pairs)),
        scale=attack_scale(mdp, epsilon),
        gram=lambda: nb.gram,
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


@dataclass(frozen=True, eq=False)
class StackedAttacks:
    """The stacked data :func:`attack_stacked` certified its answers on: ``index[i]`` is
    instance i's position b in ``stack`` (−1: not stacked); at b, the projection's x (R̂ padded
    to S·A) and λ (B, K) in ``nbs``' padded pair layout, its objective, its iterations, its
    residuals, and ``certified[b]``: the answer passed the single run's check there (its
    :class:`Attack` is made from these arrays)."""

    stack: Any  # MDPStack
    nbs: Any  # NeighbourStack
    index: np.ndarray
    x: np.ndarray
    lam: np.ndarray
    objective: np.ndarray
    iterations: np.ndarray
    residuals: dict[str, np.ndarray]
    certified: np.ndarray
    share: float


@dataclass(frozen=True, eq=False)
class AttackBatch:
    """:func:`attack_stacked`'s results, and which of them were solved alone (by :func:`attack`:
    not stackable, or not settled or not certified in the batch).  ``results`` makes each
    certified stacked :class:`Attack` on first access; ``stacked`` holds the arrays."""

    results: Sequence[Attack | RdverifyError]
    alone: tuple[int, ...]
    stacked: StackedAttacks | None = None
    mdps: tuple[Any, ...] = ()


def attack_many(
    mdps: list[MDP] | tuple[MDP, ...],
    epsilons: list[float] | tuple[float, ...],
    accuracy: Accuracy = DEFAULT,
) -> list[Attack | RdverifyError]:
    """:func:`attack_stacked`'s results alone."""
    return list(attack_stacked(mdps, epsilons, accuracy).results)


def attack_stacked(
    mdps: list[MDP] | tuple[MDP, ...],
    epsilons: list[float] | tuple[float, ...],
    accuracy: Accuracy = DEFAULT,
) -> AttackBatch:
    """The ``active-set`` pipeline's attack on many MDPs at once (each with the target it carries):
    for each, its :class:`Attack` or the :class:`RdverifyError` that :func:`attack` raises for it.

    The instances are solved together (:class:`~rdverify.core.occupancy.MDPStack`, one stacked
    Φ, :func:`~rdverify.solvers.activeset.projection_active_set_stacked`) and every answer is
    certified exactly as :func:`~rdverify.solvers.solve_qp` certifies the single one: the same
    residuals (:func:`~rdverify.solvers.certification.qp_residual_terms`), the same check and
    tolerance (:func:`~rdverify.solvers.certification.certified_stacked`).  An instance whose
    stacked answer is not settled or not certified, or one that is not a small dense
    :class:`MDP` (:func:`~rdverify.core.occupancy.stackable`), goes through :func:`attack`
    alone (its fallback, its SolverError included): its backend says so as a single run's
    does.  An instance whose π† never visits some state gets the :class:`InvalidInput` of
    :func:`~rdverify.core.neighbour.neighbours`.  ``solve_time`` is the stacked solve's time
    shared equally.  The certified answers' :class:`Attack` objects are made on first access of
    ``results`` (:func:`build_attack`, as a single run makes them).
    """
    out: list[Attack | RdverifyError | None] = [None] * len(mdps)
    alone: list[int] = []
    idx: list[int] = []
    eps_all: list[float] = [math.nan] * len(mdps)
    tgt_all: list[np.ndarray | None] = [None] * len(mdps)
    for i, (m, e) in enumerate(zip(mdps, epsilons, strict=True)):
        try:
            eps_all[i] = check_epsilon(e)
            tgt_all[i] = resolve_target(m, None)
        except RdverifyError as exc:
            out[i] = exc
            continue
        if stackable(m):
            idx.append(i)
        else:
            out[i] = _attack_alone(m, eps_all[i], tgt_all[i], accuracy)  # type: ignore[arg-type]
            alone.append(i)
    data = _solve_stacked(mdps, idx, eps_all, tgt_all, accuracy) if idx else None
    if data is not None:
        unvisited = data.nbs.unvisited()
        for b, i in enumerate(idx):
            if unvisited[b] or not data.certified[b]:
                try:
                    nb = data.nbs.instance(b)  # InvalidInput if π† misses a state, as neighbours() raises
                except RdverifyError as exc:
                    out[i] = exc
                    continue
                out[i] = _attack_alone(mdps[i], eps_all[i], tgt_all[i], accuracy, nb)  # type: ignore[arg-type]
                alone.append(i)
        data = dataclasses.replace(data, certified=data.certified & ~unvisited)

    def build(i: int) -> Attack:
        assert data is not None
        return _stacked_attack(mdps[i], tgt_all[i], eps_all[i], data, int(data.index[i]))  # type: ignore[arg-type]

    return AttackBatch(LazyResults(out, build), tuple(sorted(alone)), data, tuple(mdps))


def _solve_stacked(mdps: list[MDP] | tuple[MDP, ...], idx: list[int], eps_all: list[float],
                   tgt_all: list[np.ndarray | None], accuracy: Accuracy) -> StackedAttacks:
    """P1'' for the instances ``idx`` together: the stacked Φ, the projection's active-set steps,
    the residuals of :func:`~rdverify.solvers.certification.projection_residuals_stacked` and
    the single run's check of them (:func:`~rdverify.solvers.certification.certified_stacked`)."""
    import time

    from rdverify.core.neighbour import neighbours_stacked
    from rdverify.core.occupancy import MDPStack
    from rdverify.solvers.activeset import projection_active_set_stacked
    from rdverify.solvers.certification import certified_stacked, projection_residuals_stacked

    stack = MDPStack.of([mdps[i] for i in idx])
    nbs = neighbours_stacked(stack, [tgt_all[i] for i in idx])  # type: ignore[misc]
    B, S, A = stack.valid.shape
    eps_a = np.array([eps_all[i] for i in idx])
    x0 = stack.pad([mdps[i].R for i in idx]).reshape(B, S * A)
    q = -x0
    h = -eps_a[:, None] * nbs.pair_mask
    scale = np.array([attack_scale(mdps[i], eps_all[i]) for i in idx])
    t0 = time.perf_counter()
    x, lam, iterations, settled = projection_active_set_stacked(x0, nbs.phi, h, scale, nbs.pair_mask)
    finite = settled & np.isfinite(x).all(axis=1) & np.isfinite(lam).all(axis=1)
    residuals = projection_residuals_stacked(x, q, nbs.phi, h, lam)
    tolerances = np.array([accuracy.verify(s) for s in scale.tolist()])
    certified = certified_stacked("active-set", residuals, finite, tolerances)
    share = (time.perf_counter() - t0) / B
    objective = 0.5 * np.einsum("bi,bi->b", x, x) + np.einsum("bi,bi->b", q, x)
    index = np.full(len(mdps), -1, dtype=np.int64)
    index[idx] = np.arange(len(idx))
    for arr in (x, lam):
        arr.setflags(write=False)
    return StackedAttacks(stack, nbs, index, x, lam, objective, iterations, residuals, certified, share)


def _stacked_attack(m: MDP, tgt: np.ndarray, eps: float, data: StackedAttacks, b: int) -> Attack:
    """The :class:`Attack` of the certified stacked answer at position b, as a single run makes it
    (:func:`build_attack` on a :class:`Solution` of the instance's own x and λ)."""
    from rdverify.solvers import SolverStatus
    from rdverify.solvers.certification import residuals_of

    _, S, A = data.stack.valid.shape
    Sb, Ab = m.n_states, m.n_actions
    sol = Solution(
        backend="active-set", status=SolverStatus.OPTIMAL, success=True,
        x=data.x[b].reshape(S, A)[:Sb, :Ab].ravel(),
        z=data.lam[b].reshape(S, A - 1)[:Sb, :Ab - 1].ravel(),
        objective=float(data.objective[b]), solve_time=data.share, residuals=residuals_of(data.residuals, b),
        info={"iterations": int(data.iterations[b]), "interior_point": False},
    )
    return build_attack(m, tgt, eps, data.nbs.instance(b), sol)


def _attack_alone(mdp: Any, eps: float, tgt: np.ndarray, accuracy: Accuracy,
                  nb: Neighbours | None = None) -> Attack | RdverifyError:
    """:func:`attack` with the ``active-set`` backend for one instance, its error as a value."""
    try:
        return attack(mdp, eps, tgt, backend="active-set", accuracy=accuracy, nb=nb)
    except RdverifyError as exc:
        return exc
