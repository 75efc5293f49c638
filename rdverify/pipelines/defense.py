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
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from rdverify.core.errors import InvalidInput, RdverifyError
from rdverify.core.influence import beta_mu_stacked
from rdverify.core.mdp import MDP
from rdverify.core.neighbour import Neighbours, kept_for, neighbours, score_gaps
from rdverify.core.occupancy import (
    flow_matrix,
    kept_policy,
    kept_policy_factor,
    optimal_policy,
    policy_from_occupancy,
)
from rdverify.core.tolerances import DEFAULT, TIGHT_SET_TOLERANCE, UNIQUE_OPTIMUM_TOLERANCE, Accuracy
from rdverify.pipelines.lazy import LazyResults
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

    The policy whose LU is kept for M̂'s transitions, if any (in a pipeline: the attack's π†,
    whose Φ is kept with it), is tried first, by its neighbour gaps alone: if it beats every
    neighbour by more than UNIQUE_OPTIMUM_TOLERANCE (relative to the scale), it beats every
    deterministic policy (Lemma 2) and is the unique optimum.  Otherwise policy iteration starts
    from it (its evaluation then one triangular solve), or from the greedy policy if there is
    none; the start changes the path only: the answer is checked to be uniquely optimal
    (:func:`unique_target`), and a uniquely optimal policy is what every start ends at.
    """
    start = kept_policy(poisoned)
    if start is not None:
        try:
            kept = neighbours(poisoned, start)
        except InvalidInput:  # it misses a state (no Lemma 2 there): policy iteration decides
            kept = None
        if kept is not None:
            gaps = score_gaps(kept, poisoned.R)
            if float(np.min(gaps)) > UNIQUE_OPTIMUM_TOLERANCE * poisoned.scale:
                return unique_target(np.array(start, dtype=np.int64), kept, gaps, poisoned.scale)
    target = optimal_policy(poisoned, start=start)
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
    return (np.abs(np.asarray(gaps) - epsilon) <= tolerance).nonzero()[0].astype(np.int64)


def defense_problem(poisoned: MDP, nb: Neighbours, rows: np.ndarray) -> LinearProgram:
    """P3 as an LP in standard form (min −⟨ψ, R̂⟩), with the guessed optimal basis as its hint
    (and the LU of I − γP_{π†}ᵀ kept with Φ, if there is one: the basis's flow columns at π†;
    and Φ_ΘΦ_Θᵀ on demand, from Φ's Gram matrix)."""
    A = poisoned.n_actions
    G = np.take(nb.phi, rows, axis=0) if len(rows) else None  # always a new array ...
    if G is not None:
        np.negative(G, out=G)  # ... negated in place: −Φ_Θ
    tight_cols = nb.pair_columns()[rows]
    target = np.asarray(nb.target, dtype=np.int64)
    # read-only, as the LP's data never changes (its residuals are then computed once for the
    # backend's pre-check and the verification, rdverify.solvers.certification.lp_residuals)
    c, A_eq, b_eq = -poisoned.R.ravel(), flow_matrix(poisoned), (1.0 - poisoned.gamma) * poisoned.sigma
    h = np.zeros(len(rows)) if len(rows) else None
    for arr in (c, A_eq, b_eq, G, h):
        if arr is not None:
            arr.setflags(write=False)
    return LinearProgram(
        c=c,
        A_eq=A_eq,
        b_eq=b_eq,
        G=G,
        h=h,
        scale=poisoned.scale,
        hint=BasisHint(poisoned.n_states, A, target, tight_cols,
                       choice_factor=kept_policy_factor(poisoned, target),
                       gram=lambda: nb.gram.take(rows, 0).take(rows, 1)),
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
        objective=float((psi * poisoned.R).sum()),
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


@dataclass(frozen=True, eq=False)
class DefenseBatch:
    """:func:`defend_stacked`'s results with the stacked data they were computed from, for
    computations that follow on all instances at once (the benchmark's bound quantities).

    ``index[i]`` is result i's position in ``stack`` (−1: not stacked, defended alone) and
    ``defended[i]`` whether result i is a :class:`Defense` (known without making it: ``results``
    makes each stacked :class:`Defense` on first access).  At position b: ``phi[b, k]`` (columns
    s·A + a of the padded S×A) is row k of the instance's Φ (its rows first, zero beyond),
    ``tight[b]`` marks Θ^ε's rows, ``psi[b]`` is ψ_max, ``psi_target[b]`` ψ^{π†} and ``beta[b]``
    β^μ of its Φ (:func:`~rdverify.core.influence.beta_mu`), for every instance whose result is
    a :class:`Defense`.
    """

    results: Sequence[Defense | RdverifyError]
    stack: Any  # MDPStack of the dense instances (None if there are none)
    index: np.ndarray
    phi: np.ndarray  # (B, K, S·A)
    tight: np.ndarray  # (B, K)
    psi: np.ndarray  # (B, S·A)
    psi_target: np.ndarray  # (B, S·A)
    alone: tuple[int, ...] = ()  # the results solved alone (whole, or step 5), by :func:`defend`
    defended: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))
    beta: np.ndarray = field(default_factory=lambda: np.zeros(0))


def defend_many(
    poisoned: list[MDP] | tuple[MDP, ...],
    epsilon_defense: float | None = math.inf,
    epsilon_known: float | None = None,
    tolerance: float = TIGHT_SET_TOLERANCE,
    accuracy: Accuracy = DEFAULT,
    attacks: list[Any] | tuple[Any, ...] | None = None,
) -> list[Defense | RdverifyError]:
    """The ``active-set`` pipeline's defense (backend ``tight-basis``) of many poisoned MDPs at
    once: for each, its :class:`Defense` or the :class:`RdverifyError` :func:`defend` raises.

    The same steps as :func:`defend`, with π† recovered by one stacked policy iteration
    (:func:`~rdverify.core.occupancy.policy_iteration_stacked`) and all defense LPs solved
    together from their guessed bases (:func:`~rdverify.solvers.activeset.tight_basis_stacked`);
    every answer is certified exactly as :func:`~rdverify.solvers.solve_lp` certifies the single
    one (the same residuals, :func:`~rdverify.solvers.certification.lp_residual_terms`; the same
    check and tolerance, :func:`~rdverify.solvers.certification.certified_stacked`) and πD comes
    from ψ_max by :func:`build_defense` (Eq. 6).  A guess that is not optimal is finished by the
    same simplex pivots, for all such LPs together
    (:func:`~rdverify.solvers.activeset.finish_stacked`).  An LP the stacked methods do not
    settle (the fallback in a single run, a failed check) is solved alone by
    :func:`~rdverify.solvers.solve_lp`, as :func:`defend` would (its backend says so,
    ``tight-basis->highspy-warm``); so is every instance that is
    not a small dense :class:`MDP` (:func:`~rdverify.core.occupancy.stackable`).
    ``attacks[i]`` (optional) is the attack that made ``poisoned[i]``: its Φ is reused when
    :func:`neighbours` would return it (same read-only P and σ, same γ, the recovered π† its
    target), as after that attack in a single run.
    """
    batch = defend_stacked(poisoned, epsilon_defense, epsilon_known, tolerance, accuracy, attacks)
    return list(batch.results)


def defend_stacked(
    poisoned: list[MDP] | tuple[MDP, ...],
    epsilon_defense: float | None = math.inf,
    epsilon_known: float | None = None,
    tolerance: float = TIGHT_SET_TOLERANCE,
    accuracy: Accuracy = DEFAULT,
    attacks: list[Any] | tuple[Any, ...] | None = None,
) -> DefenseBatch:
    """:func:`defend_many` with the stacked data (:class:`DefenseBatch`)."""
    from rdverify.core.influence import beta_mu
    from rdverify.core.occupancy import MDPStack, policy_iteration_stacked, stackable

    mode, eps_d, eps_known, tol = defense_mode(epsilon_defense, epsilon_known, tolerance)  # fail early
    out: list[Defense | RdverifyError | None] = [None] * len(poisoned)
    index = np.full(len(poisoned), -1, dtype=np.int64)
    dense = [i for i, m in enumerate(poisoned) if stackable(m)]
    alone = sorted(set(range(len(poisoned))) - set(dense))
    for i in alone:
        out[i] = _defend_alone(poisoned[i], epsilon_defense, epsilon_known, tolerance, accuracy,
                               None if attacks is None else attacks[i])
    if not dense:
        e = np.zeros((0, 1, 1))
        return DefenseBatch(out, None, index, e, np.zeros((0, 1), dtype=bool), e[:, 0], e[:, 0],  # type: ignore[arg-type]
                            tuple(alone), np.array([isinstance(o, Defense) for o in out], dtype=bool),
                            np.zeros(0))
    index[dense] = np.arange(len(dense))
    stack = MDPStack.of([poisoned[i] for i in dense])
    B, S, A = stack.valid.shape
    R = stack.pad([poisoned[i].R for i in dense])
    pis = policy_iteration_stacked(stack.P, stack.gamma, R, stack.valid)
    # steps 1–4 for each instance: π†, its neighbours, ε̂, ε and Θ^ε
    Kp = max(1, int(np.max(stack.n_states * (stack.n_actions - 1))))
    phi4 = np.zeros((B, Kp, S, A))
    tight = np.zeros((B, Kp), dtype=bool)
    psi_target = np.zeros((B, S, A))
    beta = np.zeros(B)
    ready: list[tuple[int, int, Recovered, DefenseSetup]] = []  # (b, i, recovered, setup)
    for b, i in enumerate(dense):
        m = poisoned[i]
        Sb, Ab = m.n_states, m.n_actions
        try:
            target = pis[b, :Sb].copy()
            att = None if attacks is None else attacks[i]
            nb = att.nb if att is not None and kept_for(att.mdp, att.nb, m, target) else neighbours(m, target)
            rec = unique_target(target, nb, score_gaps(nb, m.R), m.scale)
            epsilon, rows = tight_set_for(rec, mode, eps_d, eps_known, tol)
        except RdverifyError as exc:
            out[i] = exc
            continue
        k = len(nb.pairs)
        phi4[b, :k, :Sb, :Ab] = np.asarray(nb.phi).reshape(k, Sb, Ab)
        tight[b, rows] = True
        psi_target[b, np.arange(Sb), target] = nb.mu_target
        beta[b] = beta_mu(nb)
        ready.append((b, i, rec, DefenseSetup(mode, epsilon, eps_d, tol, rows)))
    phi = phi4.reshape(B, Kp, S * A)
    scale = np.array([poisoned[i].scale for i in dense])
    lps = _solve_lps_stacked(stack, R, pis, phi, tight, scale, accuracy)
    built: dict[int, tuple[int, Recovered, DefenseSetup]] = {}
    for b, i, rec, setup in ready:
        if not lps.certified[b]:  # not settled or not certified in the batch: step 5 alone
            out[i] = _lp_alone(poisoned[i], rec, setup, accuracy, lps, b)
            alone.append(i)
        else:
            built[i] = (b, rec, setup)

    def build(i: int) -> Defense:
        b, rec, setup = built[i]
        return _stacked_defense(poisoned[i], rec, setup, lps, b)

    defended = np.array([isinstance(out[i], Defense) or i in built for i in range(len(poisoned))], dtype=bool)
    return DefenseBatch(LazyResults(out, build), stack, index, phi, tight, lps.psi,
                        psi_target.reshape(B, S * A), tuple(sorted(alone)), defended, beta)


def defend_attacked(
    atts: Any,
    epsilon_defense: float | None = math.inf,
    epsilon_known: float | None = None,
    tolerance: float = TIGHT_SET_TOLERANCE,
    accuracy: Accuracy = DEFAULT,
) -> DefenseBatch:
    """:func:`defend_stacked` of the poisoned MDPs of an
    :class:`~rdverify.pipelines.attack.AttackBatch`'s attacks (result i: the defense after
    the i-th :class:`~rdverify.pipelines.attack.Attack` of ``atts.results``), on the attacks'
    stacked arrays when every attack is a certified stacked one.

    Then M̂ is the stack with rewards R̂ (the attacks' x, exactly the rewards of each
    ``poisoned_mdp``), π† is recovered by the same stacked policy iteration, and where it is
    every attack's target, Φ is the attack's (as :func:`neighbours` returns it kept in a single
    run: the same read-only P and σ, γ and π†); the gaps ρ̂^{π†} − ρ̂^{π†{s;a}} = −Φ R̂
    (:func:`score_gaps`), ε̂ and its uniqueness check (:func:`unique_target`), ε and Θ^ε
    (:func:`tight_set_for`) are then computed for all instances at once, by the same
    comparisons; an instance they reject gets :func:`unique_target`'s own error.  Otherwise
    (an attack alone or failed, a recovered π† that is not the target) the poisoned MDPs go
    through :func:`defend_stacked`.  Each :class:`Defense` is made on first access of
    ``results``, from the same numbers (:func:`unique_target`, :func:`tight_set_for`,
    :func:`build_defense` on the instance's own gaps and vertex).
    """
    from rdverify.core.occupancy import policy_iteration_stacked

    mode, eps_d, eps_known, tol = defense_mode(epsilon_defense, epsilon_known, tolerance)  # fail early
    data = atts.stacked
    if not _all_stacked(atts):
        return _defend_attacks(atts, epsilon_defense, epsilon_known, tolerance, accuracy)
    stack, nbs = data.stack, data.nbs
    B, S, A = stack.valid.shape
    R = np.where(stack.real, data.x.reshape(B, S, A), 0.0)
    pis = policy_iteration_stacked(stack.P, stack.gamma, R, stack.valid)
    if not np.all((pis == nbs.targets) | ~stack.real[:, :, 0]):  # a π† not the attack's: Φ anew
        return _defend_attacks(atts, epsilon_defense, epsilon_known, tolerance, accuracy)
    recovered = _recovered_stacked(nbs, R, mode, eps_d, eps_known, tol)
    scale = recovered.scale
    lps = _solve_lps_stacked(stack, R, pis, recovered.phi, recovered.tight, scale, accuracy)
    out: list[Defense | RdverifyError | None] = [None] * B
    alone: list[int] = []

    def steps_1_to_4(b: int) -> tuple[MDP, Recovered, DefenseSetup]:
        att = atts.results[b]
        m = att.poisoned_mdp
        K = m.n_states * (m.n_actions - 1)  # its rows come first, in Φ's order
        rec = unique_target(pis[b, :m.n_states].copy(), att.nb, recovered.gaps[b, :K].copy(), m.scale)
        epsilon, rows = tight_set_for(rec, mode, eps_d, eps_known, tol)
        return m, rec, DefenseSetup(mode, epsilon, eps_d, tol, rows)

    for b in np.flatnonzero(~recovered.unique | ~lps.certified).tolist():
        try:
            m, rec, setup = steps_1_to_4(b)  # InvalidInput where ε̂ is not unique, as in a single run
        except RdverifyError as exc:
            out[b] = exc
            lps.psi[b] = 0.0
            continue
        out[b] = _lp_alone(m, rec, setup, accuracy, lps, b)  # not settled or certified: step 5 alone
        alone.append(b)

    def build(b: int) -> Defense:
        m, rec, setup = steps_1_to_4(b)
        return _stacked_defense(m, rec, setup, lps, b)

    defended = np.array([o is None or isinstance(o, Defense) for o in out], dtype=bool)
    return DefenseBatch(LazyResults(out, build), stack, np.arange(B), recovered.phi, recovered.tight, lps.psi,
                        recovered.psi_target, tuple(alone), defended, beta_mu_stacked(nbs.delta_mu))


def _all_stacked(atts: Any) -> bool:
    """Whether every attack of ``atts`` is a certified stacked answer on a read-only P and σ
    (so that its M̂ shares them and :func:`neighbours` would return its Φ kept)."""
    data = atts.stacked
    return (data is not None and len(atts.mdps) == data.index.size and bool(np.all(data.index >= 0))
            and bool(np.all(data.certified))
            and not any(m.P.flags.writeable or m.sigma.flags.writeable for m in atts.mdps))


def _defend_attacks(atts: Any, epsilon_defense: float | None, epsilon_known: float | None,
                    tolerance: float, accuracy: Accuracy) -> DefenseBatch:
    """:func:`defend_stacked` of the attacks' poisoned MDPs, after those attacks."""
    from rdverify.pipelines.attack import Attack

    attacks = [a for a in atts.results if isinstance(a, Attack)]
    return defend_stacked([a.poisoned_mdp for a in attacks], epsilon_defense, epsilon_known, tolerance,
                          accuracy, attacks=attacks)


@dataclass(frozen=True, eq=False)
class RecoveredStack:
    """Steps 2–4 of :func:`defend` for a stack whose π† is every attack's target, Φ's rows of
    each instance first (in their order, zero rows beyond): ``phi`` (B, K, S·A), the gaps
    (B, K), the rows that are real, ψ^{π†} (B, S·A), the scale 1 + max|R̂| (B,), whether ε̂ is
    unique (B,) and Θ^ε (B, K; empty where ε̂ is not unique)."""

    phi: np.ndarray
    gaps: np.ndarray
    real: np.ndarray
    psi_target: np.ndarray
    scale: np.ndarray
    unique: np.ndarray
    tight: np.ndarray


def _recovered_stacked(nbs: Any, R: np.ndarray, mode: str, eps_d: float | None, eps_known: float | None,
                       tol: float) -> RecoveredStack:
    """:func:`score_gaps` (ρ̂^{π†} − ρ̂^{π†{s;a}} = −Φ R̂), :func:`unique_target`'s test
    (ε̂ = min gap > UNIQUE_OPTIMUM_TOLERANCE·(1 + max|R̂|), Lemma 2) and :func:`tight_set_for`
    (ε = ε† (Theorem 1) or min{εD, ε̂} (Theorem 5); Θ^ε: |gap − ε| ≤ tol) for every instance
    of the :class:`~rdverify.core.neighbour.NeighbourStack` ``nbs`` at once, by the same
    comparisons."""
    B, S, A = R.shape
    rb = np.arange(B)[:, None]
    order = np.argsort(~nbs.pair_mask, axis=1, kind="stable")  # each instance's rows first, in order
    Kp = max(1, int(np.max(nbs.pair_mask.sum(axis=1))))
    order = order[:, :Kp]
    phi = nbs.phi[rb, order]
    real = nbs.pair_mask[rb, order]
    gaps = -(phi @ R.reshape(B, S * A, 1))[:, :, 0]
    eps_hat = np.where(real, gaps, np.inf).min(axis=1)
    scale = 1.0 + np.abs(R).max(axis=(1, 2))  # reward_scale(R̂), as MDP.scale
    unique = eps_hat > UNIQUE_OPTIMUM_TOLERANCE * scale
    if mode == "known":
        assert eps_known is not None
        epsilon = np.full(B, float(eps_known))
    else:
        epsilon = np.minimum(math.inf if eps_d is None else eps_d, eps_hat)
    tight = (np.abs(gaps - epsilon[:, None]) <= tol) & real & unique[:, None]
    psi_target = np.zeros((B, S, A))
    psi_target[rb, np.arange(S)[None, :], nbs.targets] = nbs.mu  # 0 on padded states
    return RecoveredStack(phi, gaps, real, psi_target.reshape(B, S * A), scale, unique, tight)


@dataclass(frozen=True, eq=False)
class StackedLPs:
    """Step 5 of :func:`defend` for a stack of instances: the vertices (ψ, y, z), how they were
    found (``vertices``, ``pivoted``: by the simplex finish), their residuals and whether the
    single run's check accepted them (``certified``); ``psi`` = max(ψ, 0), (B, S·A), which the
    caller overwrites with an LP solved alone."""

    x: np.ndarray
    y: np.ndarray
    z: np.ndarray
    vertices: np.ndarray
    pivoted: np.ndarray
    residuals: dict[str, np.ndarray]
    certified: np.ndarray
    objective: np.ndarray
    share: float
    psi: np.ndarray


def _solve_lps_stacked(stack: Any, R: np.ndarray, pis: np.ndarray, phi: np.ndarray, tight: np.ndarray,
                       scale: np.ndarray, accuracy: Accuracy) -> StackedLPs:
    """The LPs of step 5, Φ's rows of each instance in their order (by s, then a ≠ π†(s)):
    the guessed bases (:func:`~rdverify.solvers.activeset.tight_basis_stacked`), the simplex
    finish of the stuck ones (:func:`~rdverify.solvers.activeset.finish_stacked`), the
    residuals (:func:`~rdverify.solvers.certification.flow_lp_residuals_stacked`) and the single
    run's check (:func:`~rdverify.solvers.certification.certified_stacked`)."""
    import time

    from rdverify.solvers.activeset import finish_stacked, tight_basis_stacked
    from rdverify.solvers.certification import certified_stacked, flow_lp_residuals_stacked

    B, S, A = stack.valid.shape
    n = S * A
    Kp = phi.shape[1]
    kk = np.arange(Kp)[None, :]
    J = np.maximum(stack.n_actions - 1, 1)[:, None]
    ps = np.minimum(kk // J, S - 1)
    pj = kk % J
    pair_col = ps * A + pj + (pj >= pis[np.arange(B)[:, None], ps])
    c = -R.reshape(B, n)
    columns = stack.real.reshape(B, n)
    t0 = time.perf_counter()
    x, y, z, vertices, solved, finish, start = tight_basis_stacked(stack.P, stack.gamma, stack.sigma, c,
                                                                   columns, phi, pair_col, tight, pis, scale)
    pivoted = np.zeros(B, dtype=bool)
    if finish.any():  # where lp_from_basis finishes by simplex pivots, all such LPs at once
        fx, fy, fz, pivoted = finish_stacked(stack.P, stack.gamma, stack.sigma, c, columns, phi, pair_col,
                                             tight, start, finish, scale)
        x[pivoted], y[pivoted], z[pivoted] = fx[pivoted], fy[pivoted], fz[pivoted]
        solved |= pivoted
    res = flow_lp_residuals_stacked(stack.P, stack.gamma, (1.0 - stack.gamma)[:, None] * stack.sigma, c,
                                    -phi, tight, x, y, z, columns)
    # finite x, y and z on Θ, as verify_lp requires of x and y (and its duality gap, through h·z, of z)
    finite = (solved & np.isfinite(x).all(axis=1) & np.isfinite(y).all(axis=1)
              & np.isfinite(np.where(tight, z, 0.0)).all(axis=1))
    tolerances = np.array([accuracy.verify(s) for s in scale.tolist()])  # as floats, as a single run
    certified = certified_stacked("tight-basis", res, finite, tolerances)
    share = (time.perf_counter() - t0) / B
    objective = np.einsum("bi,bi->b", c, x)
    return StackedLPs(x, y, z, vertices, pivoted, res, certified, objective, share, np.maximum(x, 0.0))


def _lp_alone(m: MDP, rec: Recovered, setup: DefenseSetup, accuracy: Accuracy, lps: StackedLPs,
              b: int) -> Defense | RdverifyError:
    """Step 5 of instance b alone (:func:`_defend_lp_alone`); its ψ_max replaces the stacked one
    in ``lps.psi`` (zero if it failed)."""
    d = _defend_lp_alone(m, rec, setup, accuracy)
    S, A = _padded(lps)
    psi = lps.psi[b].reshape(S, A)
    psi[:] = 0.0
    if isinstance(d, Defense):
        psi[:m.n_states, :m.n_actions] = d.psi
    return d


def _padded(lps: StackedLPs) -> tuple[int, int]:
    """The padded (S, A) of the stack ``lps`` was solved on (S·A columns, y of length S)."""
    S = lps.y.shape[1]
    return S, lps.x.shape[1] // S


def _stacked_defense(m: MDP, rec: Recovered, setup: DefenseSetup, lps: StackedLPs, b: int) -> Defense:
    """The :class:`Defense` of the certified stacked LP at position b, as a single run makes it
    (:func:`build_defense`, πD by Eq. 6, on a :class:`Solution` of the instance's own ψ, y, z)."""
    from rdverify.solvers import SolverStatus
    from rdverify.solvers.certification import residuals_of

    S, A = _padded(lps)
    Sb, Ab = m.n_states, m.n_actions
    xb = lps.x[b].reshape(S, A)[:Sb, :Ab].ravel()
    sol = Solution(
        backend="tight-basis+simplex" if lps.pivoted[b] else "tight-basis", status=SolverStatus.OPTIMAL,
        success=True, x=xb, z=lps.z[b, setup.rows], y=lps.y[b, :Sb], objective=float(lps.objective[b]),
        solve_time=lps.share, residuals=residuals_of(lps.residuals, b),
        info={"vertices": int(lps.vertices[b]), "interior_point": False},
    )
    return build_defense(m, rec, setup, xb, sol)


def _defend_alone(poisoned: Any, epsilon_defense: float | None, epsilon_known: float | None,
                  tolerance: float, accuracy: Accuracy, att: Any = None) -> Defense | RdverifyError:
    """:func:`defend` for one instance; after its attack ``att``, as in a single run, whose
    recovery finds the attack's Φ kept by :func:`neighbours`."""
    try:
        rec = None
        if isinstance(poisoned, MDP) and att is not None:
            target = optimal_policy(poisoned)
            nb = att.nb if kept_for(att.mdp, att.nb, poisoned, target) else neighbours(poisoned, target)
            rec = unique_target(target, nb, score_gaps(nb, poisoned.R), poisoned.scale)
        return defend(poisoned, epsilon_defense, epsilon_known, tolerance, backend="tight-basis",
                      accuracy=accuracy, recovered=rec)
    except RdverifyError as exc:
        return exc


def _defend_lp_alone(poisoned: MDP, rec: Recovered, setup: DefenseSetup,
                     accuracy: Accuracy) -> Defense | RdverifyError:
    """Step 5 of :func:`defend` for one instance (the ``tight-basis`` backend with its fallback)."""
    try:
        sol = solve_lp(defense_problem(poisoned, rec.nb, setup.rows), "tight-basis", accuracy)
        assert sol.x is not None
        return build_defense(poisoned, rec, setup, sol.x, sol)
    except RdverifyError as exc:
        return exc
