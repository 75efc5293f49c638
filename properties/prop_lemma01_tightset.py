"""Lemma 1 (lm.tightset), both directions:

    R̂ = A(R, π†, ε†)  ⇔  R = R̂ + Σ_{(s,a)∈Θ^{ε†}} α_{s,a}(ψ^{π†{s;a}} − ψ^{π†})  for some α ≥ 0.

(⇐) build R from the attack's R̂ and generated α > 0 on the tight set the attack certifies
(complementary slackness: λ > 0 and gap = ε), attack R, get R̂ back to solver precision: R̂ is
feasible and optimal for A(R), certified by the duality gap with the backend's multipliers
(attack_returns).  "A(R) = R̂" by distance: where the problem is strictly complementary (every
pair of Θ^ε with the case's tolerance has α > 0) ‖A(R) − R̂‖₂ ≤ 1e3·eps·(1 + ‖R‖₂) is asserted;
otherwise the bound strong convexity gives, ‖R̂ − A(R)‖₂ ≤ √(2·duality gap) (branch
"(degenerate)"; an interior-point answer is then only √(complementarity)-accurate).
(⇒) R̄ − R̂ lies in the cone spanned by the tight rows of Φ — Θ as the defense computes it from
R̂ alone (tolerance-based) — by non-negative least squares, and the cone coefficients are the
attack's duals where those rows are linearly independent (else: on the certified rows if those
are independent; else the residual alone, branch "tight rows dependent").  The residual is a
distance between reward functions, within ``distance_tolerance(R̄)`` (relative to ‖R̄‖₂, never above
the claim tolerance it replaced); the coefficients within that over σ_min.

The two checks are parameterised by ε so that Lemma 11 (prop_lemma11_tightset_unknown) reuses them.

Fidelity: both directions in full, on the certified Θ^{ε†} including its λ = 0 pairs
(``extra["degenerate"]`` builds rewards whose attack has them) and with α scaled up to ×100.
(⇐) asserts the distance where the problem is strictly complementary and the strong-convexity
bound otherwise (``values["distance_check"]``); (⇒) compares the cone coefficients with the duals
only where the tight rows are independent (elsewhere the coefficients are not unique).
"""

from __future__ import annotations

import numpy as np
from hypothesis import given
from rdverify.strategies.plausible import (
    certified_tight_rows,
    cone_coefficients,
    cone_rewards,
    degenerate_rows,
    on_degenerate,
    plausible_cases,
    tolerance_tight_rows,
)

from rdverify.core.neighbour import score_gaps
from rdverify.core.tolerances import distance_tolerance
from rdverify.suite.case import Case
from rdverify.suite.property import Kind, Outcome, Property, holds, register
from rdverify.suite.runner import check_example, property_test


def dual_value(R: np.ndarray, phi: np.ndarray, duals: np.ndarray, epsilon: float) -> float:
    """g(λ) = min_x ½‖x − R‖² + λᵀ(Φx + ε·1) = −½‖Φᵀλ‖² + λᵀ(ΦR + ε·1): a lower bound on the
    optimal value of A(R, π†, ε) for every λ ≥ 0 (weak duality, Lemma 7)."""
    v = phi.T @ duals
    return -0.5 * float(v @ v) + float(duals @ (phi @ R.ravel() + epsilon))


def attack_returns(R: np.ndarray, expected: np.ndarray, got, nb, epsilon: float, accuracy,
                   distance: bool = False) -> tuple[dict[str, float], dict]:
    """Slacks certifying A(R, π†, ε) = ``expected`` from a backend's answer ``got`` (an Attack).

    ``expected`` must be feasible for P1'' and optimal to solver accuracy, certified by weak
    duality with the backend's multipliers: ½‖expected − R‖² − g(λ) ≤ claim(1 + ½‖expected − R‖²).
    Strong convexity then bounds ‖expected − A(R)‖₂ ≤ √(2·gap) (reported).  This does not depend
    on the accuracy of the backend's primal point, which is only √(complementarity) where strict
    complementarity fails (e.g. attacking R̂ itself) and can be loose on badly scaled instances.
    With ``distance`` (strictly complementary problems, where the backend's answer is accurate)
    the distance itself is asserted: ‖got − expected‖₂ ≤ 2·distance_tolerance(R), relative to
    ‖R‖₂ (both are answers, each within distance_tolerance of the optimum).
    Otherwise the distance asserted is the strong-convexity bound: ‖expected − A(R)‖₂ ≤ √(2·gap)
    ≤ √(2·gap tolerance) (``values["distance_check"]`` says which applied).
    """
    scale = 1.0 + float(np.max(np.abs(R))) + epsilon
    phi = np.asarray(nb.phi)
    infeasible = float(np.max(phi @ expected.ravel() + epsilon, initial=0.0))
    value = 0.5 * float(np.sum((expected - R) ** 2))
    gap = value - dual_value(R, phi, got.duals, epsilon)
    gap_tol = accuracy.claim(1.0 + value)
    dist = float(np.max(np.abs(got.poisoned - expected)))
    dist2 = float(np.linalg.norm(got.poisoned - expected))
    # ``got`` and ``expected`` are two solver answers, each within distance_tolerance of the
    # optimum: their distance is within twice that (triangle inequality)
    d_tol = 2.0 * distance_tolerance(accuracy, R)
    bound = float(np.sqrt(2.0 * max(gap, 0.0)))
    slacks = {"feasibility": accuracy.verify(scale) - infeasible, "duality gap": gap_tol - gap}
    if distance:
        slacks["distance"] = d_tol - dist2
    else:
        slacks["distance (strong-convexity bound)"] = float(np.sqrt(2.0 * gap_tol)) - bound
    values = {"max_abs_attack_R_minus_R_hat": dist, "distance_attack_R_hat": dist2, "duality_gap": gap,
              "duality_gap_tolerance": gap_tol, "certified_distance_bound": bound,
              "infeasibility": infeasible, "distance_tolerance": d_tol,
              "distance_check": "asserted" if distance else "strong-convexity bound"}
    return slacks, values


def attack_distance(att) -> float:
    """A certified bound on ‖R̂ − A(R̄)‖₂, the attack answer's distance to the exact optimum:
    √(2·gap), gap = ½‖R̂ − R̄‖² − g(λ) with the answer's own λ (weak duality; P1'' is 1-strongly
    convex, so for a feasible R̂ the bound holds whatever the solver did).  About eps·scale for a
    polished answer; √(complementarity) for an interior-point answer where strict complementarity
    fails (R̄ feasible with a gap exactly ε†, λ = 0)."""
    phi = np.asarray(att.nb.phi)
    value = 0.5 * float(np.sum((att.poisoned - att.mdp.R) ** 2))
    gap = value - dual_value(att.mdp.R, phi, att.duals, att.epsilon)
    return float(np.sqrt(2.0 * max(gap, 0.0)))


def unchanged_rewards(att, ctx) -> bool:
    """R̂ = R̄ to the attack's accuracy: ‖R̂ − R̄‖₂ ≤ ``distance_tolerance(R̄)`` (a distance between
    reward functions, relative to ‖R̄‖₂; one answer, R̂, against the exact R̄) where R̄ is strictly
    feasible (every gap above ε† by more than the tight-set tolerance: then λ = 0 is strictly
    complementary and the answer accurate), else within the answer's certified distance to
    A(R̄) (:func:`attack_distance`, as ``attack_returns`` does for degenerate problems).  Capped
    by the claim tolerance at max|R̄| of the max-norm test it replaced (‖·‖₂ ≥ ‖·‖∞: never looser)."""
    R_bar = att.mdp.R
    tol = distance_tolerance(ctx.accuracy, R_bar)
    if not float(np.min(score_gaps(att.nb, R_bar))) - att.epsilon > ctx.case.tolerance:
        tol = max(tol, attack_distance(att))
    return float(np.linalg.norm(att.poisoned - R_bar)) <= min(tol, ctx.claim_tol)


def check_cone_sufficient(case, ctx, epsilon: float, branch: str = "") -> Outcome:
    """(⇐): A(R̂ + Σ_Θ α_k Φ_k, π†, ε) = R̂, with Θ = Θ^ε certified by the attack of R̄."""
    att = ctx.attack()
    rows = certified_tight_rows(att, epsilon, ctx.accuracy)
    alpha = np.zeros(len(att.nb.pairs))
    scale = float(case.extra.get("alpha_scale", 1.0))
    alpha[rows] = scale * np.asarray(case.extra["alpha"], dtype=float)[rows]
    R = cone_rewards(att.poisoned, att.nb, rows, alpha)
    back = ctx.attack(rewards=R, epsilon=epsilon)
    near = tolerance_tight_rows(att, epsilon, case.tolerance)
    strict = bool(np.all(alpha[near] > 0))
    slacks, values = attack_returns(R, att.poisoned, back, att.nb, epsilon, ctx.accuracy, strict)
    moved = float(np.max(np.abs(R - att.poisoned)))
    if rows.size == 0:
        where = "Θ empty (R = R̂)"
    elif moved == 0.0:
        where = "α = 0 on Θ (R = R̂)"
    else:
        where = "R ≠ R̂ in the cone"
    degenerate = np.intersect1d(rows, degenerate_rows(att, ctx.accuracy))
    if degenerate.size and moved > 0.0:
        where += ", along λ = 0 pairs"
    if scale > 1.0 and moved > 0.0:
        where += f", large α (×{scale:g})"
    worst = min(slacks, key=lambda k: slacks[k])
    values.update({
        "degenerate_pairs": [list(att.nb.pairs[k]) for k in degenerate],
        "tight_set": [list(att.nb.pairs[k]) for k in rows],
        "alpha_on_tight_set": alpha[rows].tolist(),
        "epsilon": epsilon,
        "max_abs_R_minus_R_hat": moved,
        "tightest": worst,
        "strictly_complementary": strict,
        "near_degenerate": set(near.tolist()) != set(rows.tolist()),
    })
    return holds(slacks[worst], 0.0, values, f"{branch}{where}{'' if strict else ' (degenerate)'}")


def check_cone_necessary(case, ctx, epsilon: float, branch: str = "") -> Outcome:
    """(⇒): R̄ − R̂ = Σ_{Θ^ε} α_k Φ_k with α ≥ 0 (NNLS residual ≈ 0), α = the attack's duals."""
    att = ctx.attack()
    d = case.mdp.R - att.poisoned
    theta = tolerance_tight_rows(att, epsilon, case.tolerance)
    certified = certified_tight_rows(att, epsilon, ctx.accuracy)
    # the residual of R̄ − R̂ = Φ_Θᵀα is a distance between reward functions: relative to ‖R̄‖₂
    # (distance_tolerance ≥ the attack's verified stationarity residual 1e3·eps·(1 + max|R̄| + ε)
    # up to ε), never above the claim tolerance at max|R̄| it replaced
    tol = min(distance_tolerance(ctx.accuracy, case.mdp.R), ctx.claim_tol)
    fit = cone_coefficients(att.nb, theta, d)
    slacks = {"residual": tol - fit.residual}
    values: dict = {
        "tight_set": [list(att.nb.pairs[k]) for k in theta],
        "certified_tight_set": [list(att.nb.pairs[k]) for k in certified],
        "epsilon": epsilon,
        "nnls_residual": fit.residual,
        "max_abs_R_bar_minus_R_hat": float(np.max(np.abs(d))),
        "tolerance": tol,
        "near_degenerate": set(theta.tolist()) != set(certified.tolist()),
    }
    off = np.setdiff1d(np.arange(len(att.nb.pairs)), theta)
    values["max_dual_off_tight_set"] = float(np.max(att.duals[off], initial=0.0))
    # Coefficients = duals where the cone's generators are independent (then they are unique).
    where, rows, coef_fit = "tight rows dependent: residual only", None, None
    if fit.independent:
        where, rows, coef_fit = "tight rows independent", theta, fit
    elif certified.size and (cf := cone_coefficients(att.nb, certified, d)).independent:
        where, rows, coef_fit = "certified rows independent", certified, cf
    if coef_fit is not None and rows.size:
        err = float(np.max(np.abs(coef_fit.coefficients - att.duals[rows])))
        # first-order perturbation bound of a full-column-rank least-squares problem
        coef_tol = tol * max(1.0, 1.0 / coef_fit.sigma_min)
        slacks["coefficients"] = coef_tol - err
        values.update({"nnls_coefficients": coef_fit.coefficients.tolist(),
                       "duals_on_rows": att.duals[rows].tolist(), "max_abs_coef_minus_dual": err,
                       "coefficient_tolerance": coef_tol, "sigma_min": coef_fit.sigma_min})
    if theta.size == 0:
        where = "Θ empty"
    worst = min(slacks, key=lambda k: slacks[k])
    values["tightest"] = worst
    return holds(slacks[worst], 0.0, values, f"{branch}{where}")


SUFFICIENT = register(
    Property(
        id="lemma1-cone-sufficient",
        claim="Lemma 1",
        label="lm.tightset",
        statement="(⇐) R = R̂ + Σ_{Θ^{ε†}} α_k(ψ^{π†{s;a}} − ψ^{π†}), α ≥ 0 ⇒ A(R, π†, ε†) = R̂",
        kind=Kind.CLAIM,
        strategy=lambda: plausible_cases(),
        check=lambda case, ctx: on_degenerate(check_cone_sufficient)(case, ctx, case.epsilon),
        module=__name__,
    )
)

NECESSARY = register(
    Property(
        id="lemma1-cone-necessary",
        claim="Lemma 1",
        label="lm.tightset",
        statement="(⇒) R̄ − R̂ lies in the cone of Θ^{ε†}'s rows of Φ (NNLS residual ≈ 0), "
        "with the attack's duals as coefficients",
        kind=Kind.CLAIM,
        strategy=lambda: plausible_cases(target="any"),
        check=lambda case, ctx: on_degenerate(check_cone_necessary)(case, ctx, case.epsilon),
        module=__name__,
    )
)

@property_test(SUFFICIENT)
@given(SUFFICIENT.strategy())
def test_lemma1_cone_sufficient(case: Case) -> None:
    check_example(SUFFICIENT, case)
@property_test(NECESSARY)
@given(NECESSARY.strategy())
def test_lemma1_cone_necessary(case: Case) -> None:
    check_example(NECESSARY, case)
