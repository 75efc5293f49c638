"""Plausible true rewards (the cone of Lemma 1 / Lemma 11) and the other generators the lemmas need.

Lemma 1 (lm.tightset): R̂ = A(R, π†, ε†)  ⇔  R = R̂ + Σ_{(s,a)∈Θ^{ε†}} α_{s,a}(ψ^{π†{s;a}} − ψ^{π†}), α ≥ 0.
Lemma 11 (lm.tightset.unknown): the same with Θ^ε, ε = min{εD, ε̂}, for some attack parameter in (0, εD].

A Case cannot carry R̂ (the attack runs inside the check), so the strategies draw the
cone coefficients α as JSON primitives in ``case.extra`` (one per neighbour, aligned with
Φ's rows), and :func:`cone_rewards` builds R from the attack's R̂ and tight set at check
time.  :func:`cone_coefficients` is the inverse (non-negative least squares on the tight
rows of Φ).  The tight set a check uses is the one the attack *certifies*
(:func:`certified_tight_rows`, complementary slackness from the duals), not the defense's
tolerance-based one; :func:`near_degenerate` says when the two differ.

Also here: small MDPs for exhaustive enumeration (Lemma 2), targets that are already
optimal under R̄ (so that R̂ = R̄ and ε̂ > ε† happen, Lemma 11/12), and generated
policies (deterministic, stochastic, never agreeing with π†, πD, π†, a neighbour).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import scipy.optimize
from hypothesis import strategies as st
from rdverify.strategies.cases import cases, suboptimal_targets, targets
from rdverify.strategies.mdps import TRANSITIONS, mdps
from rdverify.strategies.params import (
    defense_epsilon,
    defense_factors,
    epsilons,
    gammas,
    initial_distributions,
    integer_vectors,
    normalise,
    reused,
    rewards,
    weights,
)

from rdverify.core.mdp import MDP
from rdverify.core.neighbour import Neighbours, neighbours, score_gaps
from rdverify.core.occupancy import optimal_policy
from rdverify.core.policy import neighbour
from rdverify.core.tolerances import DEFAULT, TIGHT_SET_TOLERANCE, UNIQUE_OPTIMUM_TOLERANCE, Accuracy
from rdverify.envs.paper import chain
from rdverify.pipelines.attack import Attack
from rdverify.pipelines.defense import tight_rows
from rdverify.suite.case import Case
from rdverify.suite.context import Context
from rdverify.suite.profiles import size_limits
from rdverify.suite.property import Outcome

Extra = Callable[..., dict]

# --------------------------------------------------------------------------- the cone


def n_neighbours(mdp: MDP) -> int:
    return mdp.n_states * (mdp.n_actions - 1)


@reused
def positive_alphas(k: int) -> st.SearchStrategy[list[float]]:
    """Cone coefficients α > 0 on a grid of quarters in [0.25, 2] (shrinking toward 0.25).

    Strictly positive, so that the attack of the cone reward is strictly complementary on the
    certified tight set; α = 0 (R = R̂, the degenerate end) is checked separately (Lemma 8)."""
    return integer_vectors(k, 1, 8).map(lambda x: (x / 4.0).tolist())


def alpha_extra(draw, mdp: MDP, target: np.ndarray) -> dict:
    """``extra["alpha"]``: one cone coefficient α > 0 per neighbour, aligned with Φ's rows, and
    ``extra["degenerate"]``: whether the check runs on :func:`degenerate_case` instead, and
    ``extra["alpha_scale"]``: a multiplier of α (1, 10, 100) for Lemma 1 (⇐)."""
    return {"alpha": draw(positive_alphas(n_neighbours(mdp))), "degenerate": draw(st.booleans()),
            "alpha_scale": draw(st.sampled_from(ALPHA_SCALES))}


ALPHA_SCALES = (1.0, 10.0, 100.0)
"""Multipliers of α in Lemma 1 (⇐): large α (R far from R̂ along the cone) is a regime of its own."""


def degenerate_case(case: Case, att: Attack, accuracy: Accuracy = DEFAULT) -> Case | None:
    """The case with R̄' = R̂ + Σ_{k ∈ Θ[::2]} α_k φ_k, Θ = Θ^{ε†} of the attack of R̄ (None if |Θ| < 2).

    By Lemma 1 A(R̄') = R̂, and the attack of R̄' has λ = α on every other pair of Θ and λ = 0 on
    the rest: degenerate tight pairs (gap = ε†, λ = 0) by construction, the constraints the
    defense must justify without a multiplier (issue 15, item 4)."""
    rows = certified_tight_rows(att, None, accuracy)
    if len(rows) < 2:
        return None
    alpha = np.asarray(case.extra["alpha"], dtype=float)
    R = cone_rewards(att.poisoned, att.nb, rows[::2], alpha)
    extra = {**case.extra, "degenerate": False}
    return Case(case.mdp.with_rewards(R), case.epsilon, case.epsilon_defense, case.tolerance, extra,
                case.family)


def on_degenerate(check: Callable[..., Outcome]) -> Callable[..., Outcome]:
    """``check(case, ctx, ...)`` run on :func:`degenerate_case` when ``case.extra["degenerate"]``
    (a fresh Context on the same pipeline and accuracy); on the case itself otherwise."""

    def run(case: Case, ctx: Context, *args: Any, **kwargs: Any) -> Outcome:
        if case.extra.get("degenerate"):
            new = degenerate_case(case, ctx.attack(), ctx.accuracy)
            if new is not None:
                out = check(new, Context(new, ctx.pipeline, ctx.accuracy, ctx.solved), *args, **kwargs)
                return replace(out, branch=f"λ = 0 pairs by construction: {out.branch}")
        return check(case, ctx, *args, **kwargs)

    return run


def certified_tight_rows(att: Attack, epsilon: float | None = None,
                         accuracy: Accuracy = DEFAULT) -> np.ndarray:
    """Θ^ε as the attack certifies it (rows of Φ).

    For ε = ε† (the attack's own parameter): complementary slackness both ways — the pairs with
    λ_k > solver accuracy (Attack.active_pairs) whose poisoned gap ρ̂^{π†} − ρ̂^{π†{s;a}} is ε to
    solver accuracy.  (A backend's dual on a clearly inactive pair can exceed solver accuracy while
    λ·slack passes verification — seen with slack 0.01, λ = 5e-6 — so λ alone does not decide.)
    For another ε (Lemma 11 with ε = min{εD, ε̂} ≠ ε†, where the attack of R̄ has no dual for
    that ε): the pairs whose gap equals ε to solver accuracy.
    """
    tol = accuracy.verify(att.mdp.scale + att.epsilon)
    gaps = score_gaps(att.nb, att.poisoned)
    eps = att.epsilon if epsilon is None else epsilon
    tight = np.abs(gaps - eps) <= tol
    if abs(eps - att.epsilon) <= tol:
        tight &= (att.duals > tol) | exact_ties(att, eps, accuracy)
    return np.flatnonzero(tight).astype(np.int64)


def exact_ties(att: Attack, epsilon: float, accuracy: Accuracy = DEFAULT) -> np.ndarray:
    """Pairs whose poisoned gap is ε to roundoff (``10·eps·scale``), as a boolean mask.

    Degenerate tight pairs — gap = ε† with λ = 0, common with half-grid rewards (R̄ already meets
    the constraint with equality) — belong to Θ^{ε†} (Lemma 1's cone is over every pair of Θ^{ε†},
    not only the active ones): they are the constraints the defense must justify.  The attack's
    answer is polished, so its active constraints hold to roundoff; a pair that is only within
    the verification tolerance of ε (1e3·eps) and has no multiplier is not counted."""
    gaps = score_gaps(att.nb, att.poisoned)
    return np.abs(gaps - epsilon) <= 10.0 * accuracy.eps * (att.mdp.scale + att.epsilon)


def degenerate_rows(att: Attack, accuracy: Accuracy = DEFAULT) -> np.ndarray:
    """The degenerate pairs of Θ^{ε†}: gap = ε† to roundoff and λ ≤ solver accuracy."""
    tol = accuracy.verify(att.mdp.scale + att.epsilon)
    return np.flatnonzero(exact_ties(att, att.epsilon, accuracy) & (att.duals <= tol)).astype(np.int64)


def tolerance_tight_rows(att: Attack, epsilon: float, tolerance: float = TIGHT_SET_TOLERANCE) -> np.ndarray:
    """Θ^ε as the defense computes it from R̂ alone: |gap − ε| ≤ tolerance (rdverify.pipelines.defense)."""
    return tight_rows(score_gaps(att.nb, att.poisoned), epsilon, tolerance)


def near_degenerate(att: Attack, epsilon: float, tolerance: float, accuracy: Accuracy = DEFAULT) -> bool:
    """Strict complementarity fails, or is in doubt, at ε: the defense's tolerance-based Θ differs
    from the attack-certified one (a near-tight pair with λ = 0), or, at the attack's own ε†, a
    certified pair is an exact tie without a multiplier (:func:`degenerate_rows`: gap = ε† to
    roundoff, λ = 0).  There an interior-point answer is only √(complementarity)-accurate, even
    when the two sets agree (an action-independent MDP with half-grid rewards has such ties)."""
    certified = set(certified_tight_rows(att, epsilon, accuracy).tolist())
    if certified != set(tolerance_tight_rows(att, epsilon, tolerance).tolist()):
        return True
    own = abs(epsilon - att.epsilon) <= accuracy.verify(att.mdp.scale + att.epsilon)
    return own and degenerate_rows(att, accuracy).size > 0


def cone_rewards(poisoned: np.ndarray, nb: Neighbours, rows: np.ndarray, alpha) -> np.ndarray:
    """R = R̂ + Σ_{k∈rows} α_k Φ_k (Lemma 1 / 11, the 'if' direction); ``alpha`` is aligned with Φ."""
    rows = np.asarray(rows, dtype=np.int64)
    a = np.asarray(alpha, dtype=float)[rows]
    R = np.asarray(poisoned, dtype=float).ravel() + np.asarray(nb.phi)[rows].T @ a
    return R.reshape(np.shape(poisoned))


@dataclass(frozen=True)
class ConeFit:
    """Non-negative least squares of d = R − R̂ on the rows of Φ (Lemma 1, 'only if')."""

    coefficients: np.ndarray  # α ≥ 0, aligned with ``rows``
    residual: float  # ‖Φ_rowsᵀ α − d‖∞
    sigma_min: float  # smallest singular value of Φ_rows (0 if rank deficient)
    independent: bool  # the rows are linearly independent (numerically, numpy's rank test)


def cone_coefficients(nb: Neighbours, rows: np.ndarray, difference: np.ndarray) -> ConeFit:
    """``scipy.optimize.nnls`` of ``difference`` on Φ's ``rows`` (transposed: columns are Φ_k)."""
    d = np.asarray(difference, dtype=float).ravel()
    rows = np.asarray(rows, dtype=np.int64)
    if rows.size == 0:
        return ConeFit(np.zeros(0), float(np.max(np.abs(d), initial=0.0)), math.inf, True)
    M = np.asarray(nb.phi)[rows].T  # (S·A, |rows|)
    coef, _ = scipy.optimize.nnls(M, d)
    residual = float(np.max(np.abs(M @ coef - d), initial=0.0))
    sv = np.linalg.svd(M, compute_uv=False)
    independent = int(np.linalg.matrix_rank(M)) == rows.size
    return ConeFit(coef, residual, float(sv[-1]) if independent else 0.0, independent)


# ---------------------------------------------------------------- cases for the lemmas


def plausible_cases(extra: Extra | None = None, **kwargs) -> st.SearchStrategy[Case]:
    """``strategies.cases`` with cone coefficients α in ``extra`` (plus the caller's extras)."""

    def both(draw, mdp, target):
        more = extra(draw, mdp, target) if extra is not None else {}
        return {**alpha_extra(draw, mdp, target), **more}

    return cases(extra=both, **kwargs)


@st.composite
def optimal_target_cases(draw, family: str | None = None, defense: str = "any",
                         extra: Extra | None = None) -> Case:
    """Cases whose target is optimal under R̄ (the case Lemma 11/12 add to Lemma 1/8);
    ``defense="between"`` puts εD in [ε†, ε̂) (ε̂ = the margin > ε†).

    When π† is the unique optimum, by a margin m, ε† is capped at m/2: then R̂ = R̄ and
    ε̂ = m > ε† (Θ^{ε̂} is then not the attack's tight set).  With ties (m = 0) the attack is active.
    """
    mdp = draw(mdps(family))
    tgt = optimal_policy(mdp)
    mdp = mdp.with_target(tgt)
    eps = draw(epsilons())
    margin = float(np.min(score_gaps(neighbours(mdp, tgt), mdp.R)))
    if margin > UNIQUE_OPTIMUM_TOLERANCE * mdp.scale:
        eps = min(eps, margin / 2)
    eps_d = defense_epsilon(draw, eps, defense, epsilon_hat=margin)
    more = extra(draw, mdp, tgt) if extra is not None else {}
    return Case(mdp, eps, eps_d, TIGHT_SET_TOLERANCE, more, mdp.name)


MAX_POLICIES = 256
"""Exhaustive enumeration (Lemma 2) only on MDPs with A^S ≤ this many deterministic policies."""


@st.composite
def small_mdps(draw, max_policies: int = MAX_POLICIES) -> MDP:
    """An ergodic MDP with at most ``max_policies`` deterministic policies (any family but 'paper',
    whose only small member, the chain with 4–6 states, is included)."""
    fam = draw(st.sampled_from(("dense", "sparse", "special", "near-special", "bandit", "chain")))
    max_s, max_a = size_limits()
    if fam == "chain":
        base = chain(draw(st.integers(4, 6)))
        R = draw(rewards(base.n_states, 2))
        return MDP(base.P, R, base.sigma, base.gamma, name=f"{base.name}/generated")
    if fam == "bandit":
        A = draw(st.integers(2, max(max_a, 7)))
        return MDP(np.ones((1, A, 1)), draw(rewards(1, A, 8)), np.ones(1), draw(gammas()), name="bandit")
    A = draw(st.integers(2, max_a))
    S = draw(st.integers(2, min(max_s, int(math.log(max_policies) / math.log(A) + 1e-9))))  # S = 1: bandit
    P = draw(TRANSITIONS[fam](S, A))
    return MDP(P, draw(rewards(S, A)), draw(initial_distributions(S)), draw(gammas()), name=fam)


@st.composite
def small_cases(draw, extra: Extra | None = None) -> Case:
    """Suboptimal-target cases on :func:`small_mdps` (A^S ≤ 256), εD any."""
    mdp = draw(small_mdps())
    tgt = draw(suboptimal_targets(mdp))
    mdp = mdp.with_target(tgt)
    eps = draw(epsilons())
    factor = draw(defense_factors())
    eps_d = math.inf if math.isinf(factor) else factor * eps
    more = extra(draw, mdp, tgt) if extra is not None else {}
    return Case(mdp, eps, eps_d, TIGHT_SET_TOLERANCE, more, mdp.name)


# ------------------------------------------------------------------------ policies

POLICY_KINDS = ("deterministic", "stochastic", "disagree", "defense", "target", "neighbour")
"""What a generated policy is: a drawn deterministic or stochastic one, one that never agrees
with π† (Lemma 9), the pipeline's πD, π† itself, or a neighbour π†{s;a}."""


@st.composite
def policy_extra(draw, mdp: MDP, target: np.ndarray, kinds: tuple[str, ...] = POLICY_KINDS,
                 key: str = "policy") -> dict:
    """``extra[key]``: a policy description as JSON primitives (decoded by :func:`decode_policy`)."""
    S, A = mdp.n_states, mdp.n_actions
    kind = draw(st.sampled_from(kinds))
    if kind == "deterministic":
        data = [int(a) for a in draw(targets(S, A))]
    elif kind == "stochastic":
        data = draw(weights(S * A, 0, 3)).reshape(S, A).tolist()
    elif kind == "disagree":
        data = draw(integer_vectors(S, 1, A - 1)).tolist()
    elif kind == "neighbour":
        data = [draw(st.integers(0, S - 1)), draw(st.integers(1, A - 1))]
    else:
        data = None
    return {key: {"kind": kind, "data": data}}


def policy_extras(kinds: tuple[str, ...] = POLICY_KINDS, key: str = "policy",
                  also: Extra | None = None) -> Extra:
    """An ``extra`` function for :func:`strategies.cases` drawing one policy (and ``also``'s extras)."""

    def extra(draw, mdp, target):
        more = also(draw, mdp, target) if also is not None else {}
        return {**draw(policy_extra(mdp, target, kinds, key)), **more}

    return extra


def decode_policy(spec: dict, mdp: MDP, target: np.ndarray,
                  defense_policy: Callable[[], np.ndarray] | None = None) -> np.ndarray:
    """The (S, A) policy a :func:`policy_extra` description stands for."""
    S, A = mdp.n_states, mdp.n_actions
    kind, data = spec["kind"], spec["data"]
    tgt = np.asarray(target, dtype=np.int64)
    if kind == "deterministic":
        det = np.asarray(data, dtype=np.int64)
    elif kind == "disagree":
        det = (tgt + np.asarray(data, dtype=np.int64)) % A
    elif kind == "target":
        det = tgt
    elif kind == "neighbour":
        s, off = int(data[0]), int(data[1])
        det = neighbour(tgt, s, (int(tgt[s]) + off) % A)
    elif kind == "stochastic":
        return np.array([normalise(np.asarray(w)) for w in data])
    elif kind == "defense":
        if defense_policy is None:
            raise ValueError("a 'defense' policy needs the defense")
        return np.asarray(defense_policy(), dtype=float)
    else:
        raise ValueError(f"unknown policy kind {kind!r}")
    out = np.zeros((S, A))
    out[np.arange(S), det] = 1.0
    return out


__all__ = [
    "ConeFit", "MAX_POLICIES", "POLICY_KINDS", "alpha_extra", "positive_alphas", "certified_tight_rows",
    "degenerate_case", "degenerate_rows", "exact_ties", "on_degenerate",
    "cone_coefficients", "cone_rewards", "decode_policy", "near_degenerate", "n_neighbours",
    "optimal_target_cases", "plausible_cases", "policy_extra", "policy_extras", "small_cases",
    "small_mdps", "tolerance_tight_rows",
]
