"""Shared quantities of the theorem/proposition properties (no property is registered here).

The claims of Section 4–5 and Appendix A all talk about the same handful of numbers:
the attack's tight set, scores ρ̄/ρ̂ of π†, πD and π*, the influences Δ^{πD}, Δ^{π†}, Δ̂,
the alignments Γ_{s,a} and the bound of Theorem 2 (Eq. thm_attack_influence).  They are
computed here once, from exact MDP solves (``rdverify.core.occupancy``/``rdverify.core.influence``).

Tight sets (issue 3, "numerical policy"):

* ``active_rows``: the tight set the attack *actually produced*, Θ_λ = {k: λ_k > 0} (complementary
  slackness from the solver's duals).  R̄ − R̂ = Φᵀλ is supported on it, so every claim whose
  proof expands R̄ − R̂ by Lemma 1 is checked on Θ_λ — the strongest form of the claim;
* ``exact_tight_rows``: Θ^{ε†} up to solver accuracy (|gap − ε†| ≤ verify tolerance), the pairs
  along which plausible rewards may be built (Lemma 1 cone);
* the defense's own ``Defense.tight_rows`` (tolerance 1e-4): what its LP constrained.
  When it differs from Θ_λ the example is *near-degenerate* and is counted.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from rdverify.properties.prop_lemma01_tightset import (  # at import: it has a @given test
    attack_distance,
    attack_returns,
)

from rdverify.core.influence import zeta_factor, zeta_terms
from rdverify.core.mdp import MDP
from rdverify.core.neighbour import Neighbours, alignment, score_gaps
from rdverify.core.occupancy import occupancy, optimal_policy, optimal_score, score
from rdverify.core.tolerances import Accuracy, certificate_tolerance, score_tolerance
from rdverify.pipelines.attack import Attack
from rdverify.pipelines.defense import Defense
from rdverify.suite.property import Outcome, Verdict

Check = tuple[float, float]
"""(margin, tolerance) of one inequality: holds when margin ≥ −tolerance."""


def all_hold(checks: dict[str, Check], values: dict[str, Any] | None = None, branch: str = "") -> Outcome:
    """PASS when every check holds; the margin is the smallest (for Hypothesis' ``target``)."""
    vals = dict(values or {})
    failed = [name for name, (m, tol) in checks.items() if not m >= -tol]
    for name, (m, _) in checks.items():
        vals[f"margin[{name}]"] = float(m)
    margin = min((m for m, _ in checks.values()), default=math.inf)
    return Outcome(Verdict.PASS if not failed else Verdict.VIOLATION, float(margin), vals, branch,
                   "failed: " + ", ".join(failed) if failed else "")


def active_rows(att: Attack, accuracy: Accuracy) -> np.ndarray:
    """Θ_λ: neighbours with λ > 0 beyond solver accuracy *and* a tight constraint.

    Complementary slackness: λ_k > 0 only where ρ̂^{π†} − ρ̂^{π†{s;a}} = ε†.  Interior-point duals
    carry noise of the order of the solver accuracy times the largest λ (e.g. λ = 1e-5 on a pair
    with slack 5e-3 next to λ = 85 elsewhere), which ``Attack.active_pairs`` (λ threshold alone)
    would count as active; such pairs are left out here (``dual_noise_rows`` lists them)."""
    tol = accuracy.verify(att.mdp.scale)
    tight = set(map(int, exact_tight_rows(att, accuracy)))
    return np.array([k for k in np.flatnonzero(att.duals > tol) if int(k) in tight], dtype=np.int64)


def dual_noise_rows(att: Attack, accuracy: Accuracy) -> np.ndarray:
    """Pairs with λ above the threshold but a slack constraint (numerical noise in the duals)."""
    tol = accuracy.verify(att.mdp.scale)
    tight = set(map(int, exact_tight_rows(att, accuracy)))
    return np.array([k for k in np.flatnonzero(att.duals > tol) if int(k) not in tight], dtype=np.int64)


def exact_tight_rows(att: Attack, accuracy: Accuracy) -> np.ndarray:
    """Θ^{ε†} of R̂ up to solver accuracy: |ρ̂^{π†} − ρ̂^{π†{s;a}} − ε†| ≤ verify tolerance."""
    gaps = score_gaps(att.nb, att.poisoned)
    tol = accuracy.verify(att.poisoned_mdp.scale + att.epsilon)
    return np.flatnonzero(np.abs(gaps - att.epsilon) <= tol).astype(np.int64)


def is_near_degenerate(dfn: Defense, att: Attack, accuracy: Accuracy) -> bool:
    """The defense's tolerance-based tight set differs from the attack's Θ_λ."""
    return set(map(int, dfn.tight_rows)) != set(map(int, active_rows(att, accuracy)))


def same_target(att: Attack, dfn: Defense) -> bool:
    return bool(np.array_equal(att.target, dfn.target))


def cone_rewards(att: Attack, rows: np.ndarray, alpha: list[float], scale: float = 1.0) -> np.ndarray:
    """Lemma 1: R = R̂ + scale·Σ_{k ∈ rows} α_k φ_k (α indexed by neighbour, ≥ 0)."""
    phi = np.asarray(att.nb.phi)
    coef = np.zeros(phi.shape[0])
    for k in rows:
        coef[k] = scale * float(alpha[int(k) % len(alpha)])
    return att.poisoned + (phi.T @ coef).reshape(att.poisoned.shape)


def cone_support(rows: np.ndarray, alpha: list[float]) -> np.ndarray:
    """The rows of ``rows`` that get a positive coefficient from ``alpha``."""
    return np.array([k for k in rows if alpha[int(k) % len(alpha)] > 0], dtype=np.int64)


def scores(true_mdp: MDP, poisoned: MDP, target: np.ndarray, policy: np.ndarray) -> dict[str, float]:
    """ρ̄, ρ̂ of π† and of ``policy``, ρ̄^{π*}, and the influences Δ^{π}, Δ^{π†}, Δ̂ (Section 4)."""
    opt = optimal_score(true_mdp)
    rb_d, rh_d = score(true_mdp, policy), score(poisoned, policy)
    rb_t, rh_t = score(true_mdp, target), score(poisoned, target)
    return {
        "rho_bar_opt": opt,
        "rho_bar_D": rb_d,
        "rho_hat_D": rh_d,
        "rho_bar_T": rb_t,
        "rho_hat_T": rh_t,
        "Delta_D": opt - rb_d,
        "Delta_T": opt - rb_t,
        "Delta_hat": rh_t - rh_d,
    }


def condition_gaps(nb: Neighbours, rows: np.ndarray, psi: np.ndarray) -> np.ndarray:
    """D_k = Γ_k(π) − Γ_k(π†) for k in rows (Eq. attack_influence_condition: all ≥ 0)."""
    gam = alignment(nb, psi)[rows]
    gam_t = alignment(nb, nb.psi_target)[rows]
    return gam - gam_t


def theorem2_bound(
    mdp: MDP, nb: Neighbours, rows: np.ndarray, psi: np.ndarray, epsilon: float, q: dict[str, float]
) -> tuple[float, float, str]:
    """(bound, ζ/(1+ζ), branch) of Eq. thm_attack_influence with ζ exact over Θ = rows.

    ζ = 0 if Θ = ∅; ζ = ∞ (factor 1) if some Γ(πD) = Γ(π†) (Remark zeta_infinity)."""
    factor = zeta_factor(mdp, nb, rows, psi)
    if len(rows) == 0:
        branch = "Θ empty (ζ = 0)"
    else:
        _, D = zeta_terms(mdp, nb, rows, psi)
        branch = "ζ = ∞" if np.any(D <= 0) else "ζ finite"
    dh, dt = q["Delta_hat"], q["Delta_T"]
    bound = max(dh, factor * (dt + epsilon) + (dh - epsilon))
    return bound, factor, branch


def policy_psi(mdp: MDP, dfn: Defense) -> np.ndarray:
    """ψ^{πD}, recomputed exactly from πD (Eq. 6) rather than taken from the LP's ψ_max."""
    return occupancy(mdp, dfn.policy)


CONDITION_TOLERANCE = 1e-9
"""Γ(πD) − Γ(π†) ≥ −1e-9 counts as meeting Eq. attack_influence_condition (occupancy units).
A difference within it is a tie: zeta_factor then uses the ζ = ∞ convention (factor 1), and a
bound broken by λ·1e-9 is far below the claim tolerance."""


def reward_tol(accuracy: Accuracy, R: np.ndarray, epsilon: float) -> float:
    """The claim tolerance at the scale of the reward function R (rdverify.core.tolerances).

    Reward-scale: kept for the canaries and conjectures not yet put in their quantities' units, and
    as the cap of the tolerances below, which are never above it (issue 15: none loosened)."""
    return accuracy.claim(1.0 + float(np.max(np.abs(R))) + epsilon)


def score_tol(accuracy: Accuracy, R: np.ndarray, epsilon: float, cap: np.ndarray | None = None) -> float:
    """A score (difference) of one solver answer under R: ``score_tolerance(R)``, capped by the
    claim tolerance it replaced (``reward_tol`` at ``cap``'s scale, R's by default)."""
    return min(score_tolerance(accuracy, R), reward_tol(accuracy, R if cap is None else cap, epsilon))


def hat_error(att: Attack, psi_delta: np.ndarray) -> float:
    """What a score difference ⟨ψ_Δ, R̂⟩ under the attack's answer (Δ̂ = ρ̂^{π†} − ρ̂^{πD}, ψ_Δ =
    ψ^{π†} − ψ^{πD}) can be off from its value under the exact A(R̄): ‖ψ_Δ‖₂·:func:`attack_distance`
    (Cauchy–Schwarz)."""
    return float(np.linalg.norm(np.asarray(psi_delta))) * attack_distance(att)


def bound_tol(accuracy: Accuracy, R: np.ndarray, R_hat: np.ndarray, epsilon: float,
              hat_err: float = 0.0) -> float:
    """An influence bound (Theorem 2/3's Eq. thm_attack_influence and its proof's step): its margin
    is made of scores of πD, one LP answer, under R (Δ^{πD}) *and* under R̂ (Δ̂); each is within its
    own ``score_tolerance``, so the margin within their sum (triangle inequality), plus ``hat_err``
    (:func:`hat_error`: Δ̂'s error from the attack answer R̂ itself), capped by the claim tolerance
    at R's scale it replaced."""
    return min(score_tolerance(accuracy, R) + score_tolerance(accuracy, R_hat) + hat_err,
               reward_tol(accuracy, R, epsilon))


def certificate_tol(accuracy: Accuracy, att: Attack, R: np.ndarray, coef: np.ndarray,
                    epsilon: float) -> float:
    """ρ_R(π) − ρ̂(π) for R = R̂ + Σ_k c_k φ_k + r (Lemma 1): ``certificate_tolerance`` (Σ c_k·Γ
    tolerance in μ(s)² units + score tolerance of R̂ + max|r|, r recomputed here), capped by the
    claim tolerance at R's scale it replaced (as Theorem 1's certificate)."""
    nb = att.nb
    R_hat = att.poisoned
    residual = float(np.max(np.abs(R - R_hat - (np.asarray(nb.phi).T @ coef).reshape(R.shape))))
    mu_k = nb.mu_target[[s for s, _ in nb.pairs]]
    return min(certificate_tolerance(accuracy, R_hat, coef, mu_k, residual), reward_tol(accuracy, R, epsilon))


def plausible_coefficients(case, att: Attack, accuracy: Accuracy) -> dict[str, np.ndarray]:
    """The coefficients c ≥ 0 of R − R̂ = Σ_k c_k φ_k for each reward of :func:`plausible_rewards`:
    the attack's duals λ for R̄ (stationarity of P1''), scale·α on Θ^{ε†} for the cone."""
    out = {"R̄": np.maximum(np.asarray(att.duals, dtype=float), 0.0)}
    if "alpha" in case.extra:
        theta = exact_tight_rows(att, accuracy)
        alpha, scale = case.extra["alpha"], case.extra.get("alpha_scale", 1.0)
        coef = np.zeros(len(att.nb.pairs))
        for k in theta:
            coef[k] = scale * float(alpha[int(k) % len(alpha)])
        out["cone"] = coef
    return out


def plausible_rewards(case, att: Attack, accuracy: Accuracy) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """True rewards to check a worst-case claim on, each with the tight set its R − R̂ lives on:
    the case's R̄ (on Θ_λ) and, when the case has cone coefficients, R = R̂ + scale·Σ α φ over
    Θ^{ε†} (on the support of α) — plausible by Lemma 1."""
    out = {"R̄": (case.mdp.R, active_rows(att, accuracy))}
    if "alpha" in case.extra:
        theta = exact_tight_rows(att, accuracy)
        alpha, scale = case.extra["alpha"], case.extra.get("alpha_scale", 1.0)
        out["cone"] = (cone_rewards(att, theta, alpha, scale), cone_support(theta, alpha))
    return out


def influence_bound_checks(case, ctx, att: Attack, dfn: Defense, epsilon: float,
                           factor_cap=None) -> tuple[dict[str, Check], dict[str, Any], list[str]]:
    """Theorem 2's bound (Eq. thm_attack_influence) for πD on every plausible reward whose tight
    set meets the condition Γ(πD) ≥ Γ(π†).  ``factor_cap(q)`` optionally replaces ζ/(1+ζ) by a
    larger factor (Theorem 3's (1+2x)/(2+x)) and checks ζ/(1+ζ) ≤ it as well.

    Returns the checks, values and the branch of each reward that met the condition."""
    poisoned = att.poisoned_mdp
    psi = policy_psi(poisoned, dfn)
    checks: dict[str, Check] = {}
    values: dict[str, Any] = {}
    met: list[str] = []
    for name, (R, rows) in plausible_rewards(case, att, ctx.accuracy).items():
        q = scores(case.mdp.with_rewards(R), poisoned, case.target, dfn.policy)
        D = condition_gaps(att.nb, rows, psi)
        values[f"min_condition_gap[{name}]"] = float(np.min(D, initial=np.inf))
        values[f"theta[{name}]"] = len(rows)
        if len(rows) and float(np.min(D)) < -CONDITION_TOLERANCE:
            values[f"branch[{name}]"] = "condition fails"
            continue
        bound, factor, branch = theorem2_bound(poisoned, att.nb, rows, psi, epsilon, q)
        if factor_cap is not None:
            cap = factor_cap()
            # both sides are dimensionless; ζ comes from πD, i.e. from an LP answer verified to
            # accuracy.verify() (a fixed 1e-9 failed by 8.1e-9 at equality on cvxpy-Clarabel)
            checks[f"ζ/(1+ζ) ≤ (1+2x)/(2+x) ({name})"] = (cap - factor, ctx.accuracy.verify())
            dh, dt = q["Delta_hat"], q["Delta_T"]
            bound = max(dh, cap * (dt + epsilon) + (dh - epsilon))
            values[f"factor_cap[{name}]"] = cap
        # scores of πD under R and under R̂, and Δ̂'s error from R̂ (bound_tol); was the claim
        # tolerance at R's scale
        b_tol = bound_tol(ctx.accuracy, R, poisoned.R, epsilon, hat_error(att, att.nb.psi_target - psi))
        checks[f"Δ^πD ≤ bound ({name})"] = (bound - q["Delta_D"], b_tol)
        # the step Eq. eq.proof.attack_influence_a.1 of the proof, with π* optimal under R:
        # (ρ^{π*} − ρ̂^{π*}) − (ρ^{πD} − ρ̂^{πD}) ≤ ζ/(1+ζ)·((ρ^{π*} − ρ̂^{π*}) − (ρ^{π†} − ρ̂^{π†}))
        true_mdp = case.mdp.with_rewards(R)
        star = optimal_policy(true_mdp)
        d_star = q["rho_bar_opt"] - score(poisoned, star)
        lhs = d_star - (q["rho_bar_D"] - q["rho_hat_D"])
        rhs = factor * (d_star - (q["rho_bar_T"] - q["rho_hat_T"]))
        checks[f"Eq. proof.attack_influence_a.1 ({name})"] = (rhs - lhs, b_tol)
        values.update({f"{k}[{name}]": v for k, v in q.items()})
        values[f"bound[{name}]"] = bound
        values[f"zeta_factor[{name}]"] = factor
        values[f"branch[{name}]"] = branch
        met.append(f"{name}: {branch}")
    return checks, values, met


def plausibility_checks(ctx, R: np.ndarray, expected: np.ndarray, epsilon: float,
                        support: np.ndarray, name: str = "A(R) = R̂") -> tuple[dict[str, Check], dict]:
    """Certify A(R, π†, ε) = ``expected`` from the pipeline's attack of R (Lemma 1, 'if').

    Delegates to the lemma properties' ``attack_returns``: ``expected`` must be feasible and attain
    the optimal value ½‖· − R‖² of the solver's answer (strong convexity: it is the minimiser);
    the distance to the solver's answer is asserted only when the problem is strictly complementary
    — every pair of Θ^ε with the defense's tolerance has a positive coefficient in R − R̂ (``support``).
    Otherwise (e.g. R = R̂ + α φ_k along one pair of a larger tight set, or R = R̂ itself) an
    interior-point or advantage-form answer is accurate only to √(complementarity)."""
    att = ctx.attack(rewards=R, epsilon=epsilon)
    near = set(map(int, np.flatnonzero(np.abs(score_gaps(att.nb, expected) - epsilon) <= ctx.case.tolerance)))
    strict = near.issubset(set(map(int, support)))
    slacks, values = attack_returns(R, expected, att, att.nb, epsilon, ctx.accuracy, strict)
    return ({f"{name}: {k}": (v, 0.0) for k, v in slacks.items()},
            {f"{name}: {k}": v for k, v in values.items()})
