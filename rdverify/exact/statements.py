"""Each property's own statement, evaluated exactly (issue 11, item 4).

One function per property id, mirroring the property's ``check`` in ``properties/prop_*.py`` on
the exact quantities of :class:`~rdverify.exact.quantities.Builder`.  Exact semantics where the
float check has a numerical tolerance: inequalities are exact (margin ≥ 0, no claim tolerance);
Theorem 2's condition Γ(πD) ≥ Γ(π†) is exact (the float check accepts −1e-9); "πD ≠ π†" is
ψ^{πD} ≠ ψ^{π†} exactly.  Properties without an entry here stay float-only
(docs/certificates.md lists them with the reason).
"""

from __future__ import annotations

from collections.abc import Callable

from flint import fmpq

from rdverify.exact.quantities import (
    Builder,
    Expr,
    NotCertified,
    add,
    const,
    emax,
    emax_bounded,
    mul,
    sub,
)
from rdverify.exact.rational import column, entries, exact


def _scores(b: Builder, R: str, policy: str) -> dict[str, Expr]:
    """The float ``scores``: ρ̄ of π*, πD, π† under R, ρ̂ of πD and π†, Δ^{πD}, Δ^{π†}, Δ̂."""
    opt = b.optimum(R)
    rb_d, rh_d = b.score(R, policy), b.score("R_hat", policy)
    rb_t, rh_t = b.score(R, "target"), b.score("R_hat", "target")
    return {
        "rho_bar_D": rb_d,
        "rho_hat_D": rh_d,
        "rho_bar_T": rb_t,
        "rho_hat_T": rh_t,
        "Delta_D": sub(opt, rb_d),
        "Delta_T": sub(opt, rb_t),
        "Delta_hat": sub(rh_t, rh_d),
    }


def _condition(b: Builder, rows: list[int], policy: str) -> list[tuple[Expr, str]]:
    """Eq. attack_influence_condition, exactly: D_k = Γ_k(πD) − Γ_k(π†) ≥ 0 on ``rows``."""
    return [(sub(b.alignment(k, policy), b.alignment(k, "target")), ">=") for k in rows]


def _factor(b: Builder, rows: list[int], policy: str) -> tuple[Expr, list[tuple[Expr, str]]]:
    """ζ/(1+ζ) of Theorem 2 and the branch conditions that choose it (``zeta_factor``):
    0 if Θ = ∅; 1 if some D_k ≤ 0 (ζ = ∞); else max_k N_k/(N_k + D_k), N_k = max Γ_k − Γ_k(πD),
    with max Γ_k exact for the rows that may attain the max and an upper bound for the others
    (``max_bounded``)."""
    if not rows:
        return const(0), []
    D = {k: sub(b.alignment(k, policy), b.alignment(k, "target")) for k in rows}
    values = {k: b.values[b.alignment(k, policy)] - b.values[b.alignment(k, "target")] for k in rows}
    low = min(rows, key=lambda k: values[k])
    if values[low] <= 0:
        return const(1), [(["neg", D[low]], ">=")]
    def ratio(opt: str, k: int) -> Expr:
        n = sub(opt, b.alignment(k, policy))
        return ["/", n, add(n, D[k])]

    def ratio_value(opt: fmpq, k: int) -> fmpq:
        n = opt - b.values[b.alignment(k, policy)]
        return n / (n + values[k])

    # N/(N + D) grows with N when D > 0 (the branch conditions), so a row whose ratio with an upper
    # bound of max Γ_k (bound_value: LP weak duality, short numbers) is at most an exact ratio
    # cannot attain the max: only the rows above the best exact ratio so far are solved exactly
    upper = {k: ratio_value(b.bound_value(b.phi_reward(k))[1], k) for k in rows}
    exact_rows: list[int] = []
    best: fmpq | None = None
    for k in sorted(rows, key=lambda k: upper[k], reverse=True):
        if best is not None and upper[k] <= best:
            break
        exact_rows.append(k)
        v = ratio_value(b.values[b.max_alignment(k)], k)
        best = v if best is None or v > best else best
    factor = emax_bounded(
        [ratio(b.max_alignment(k), k) for k in exact_rows],
        [ratio(b.max_alignment_bound(k), k) for k in rows if k not in exact_rows],
    )
    return factor, [(D[k], ">") for k in rows]


def _bound(q: dict[str, Expr], factor: Expr, eps: Expr) -> Expr:
    """max{Δ̂, factor·(Δ^{π†} + ε†) + Δ̂ − ε†} (Eq. thm_attack_influence)."""
    dh = q["Delta_hat"]
    return emax(dh, add(mul(factor, add(q["Delta_T"], eps)), sub(dh, eps)))


# ---------------------------------------------------------------- canaries


def canary_target_certifies(b: Builder) -> None:
    b.check("ρ̄^π† ≥ ρ̂^π†", sub(b.score("R_bar", "target"), b.score("R_hat", "target")))


def canary_defense_never_worse(b: Builder) -> None:
    pol = b.defense("known")
    for name, (R, _) in b.plausible().items():
        q = _scores(b, R, pol)
        b.check(f"Δ^πD ≤ Δ^π† ({name})", sub(q["Delta_T"], q["Delta_D"]))


def canary_half_factor_general(b: Builder) -> None:
    pol = b.defense("known")
    eps = b.instance_value("epsilon")
    for name, (R, rows) in b.plausible().items():
        q = _scores(b, R, pol)
        b.check(
            f"Δ^πD ≤ ½-bound ({name})",
            sub(_bound(q, const(exact(0.5)), eps), q["Delta_D"]),
            when=_condition(b, rows, pol),
        )


def canary_thm2_without_condition(b: Builder) -> None:
    pol = b.defense("known")
    eps = b.instance_value("epsilon")
    for name, (R, rows) in b.plausible().items():
        q = _scores(b, R, pol)
        factor, branch = _factor(b, rows, pol)
        b.check(f"Δ^πD ≤ bound ({name})", sub(_bound(q, factor, eps), q["Delta_D"]), when=branch)


def canary_underestimate_moves(b: Builder) -> None:
    if b.inst.epsilon_defense is None or not b.inst.epsilon_defense < b.inst.epsilon:
        return  # vacuous: εD ≥ ε†
    pol = b.defense("unknown")
    b.check("πD ≠ π† (ψ^{πD} ≠ ψ^{π†})", b.psi_distance(pol, "target"), strict=True)


# ---------------------------------------------------------------- conjectures


def conj_defense_beats_target(b: Builder) -> None:
    pol = b.defense("known")
    for name, (R, rows) in b.plausible().items():
        q = _scores(b, R, pol)
        b.check(f"ρ̄^πD ≥ ρ̄^π† ({name})", sub(q["rho_bar_D"], q["rho_bar_T"]), when=_condition(b, rows, pol))


def conj_hat_influence_general(b: Builder) -> None:
    pol = b.defense("known")
    q = _scores(b, "R_bar", pol)
    b.check("Δ̂ ≤ |S|ε†", sub(mul(b.instance_value("states"), b.instance_value("epsilon")), q["Delta_hat"]))


def conj_loose_tolerance_certifies(b: Builder) -> None:
    plausible = b.plausible()
    for mode in ("unknown", "known"):
        pol = b.defense(mode, tolerance=exact(0.1), loose="@0.1")
        for name, (R, _) in plausible.items():
            b.check(f"ρ̄ ≥ ρ̂ ({mode}, {name})", sub(b.score(R, pol), b.score("R_hat", pol)))


# ---------------------------------------------------------------- claims


def thm1_defense_known(b: Builder) -> None:
    """Theorem 1: P3 (known ε†) is feasible (Γ(πD) ≥ 0 on its Θ, on Θ_λ and on Θ^{ε†}) and
    ρ̄^{πD} ≥ ρ̂^{πD} on R̄ and the cone reward.  Optimality in P3 is proved by the exact LP dual
    (stronger than the float check's comparison with sampled policies)."""
    pol = b.defense("known")
    d = b.defenses["known"]
    for label, rows in (
        ("P3's tight set", list(d.theta)),
        ("Θ_λ", b.theta_lambda()),
        ("Θ^ε†", b.theta_exact()),
    ):
        for k in rows:
            b.check(f"Γ_{k}(πD) ≥ 0 on {label}", b.alignment(k, pol))
    for name, (R, _) in b.plausible().items():
        b.check(f"ρ̄^πD ≥ ρ̂^πD ({name})", sub(b.score(R, pol), b.score("R_hat", pol)))


def _influence_bound(b: Builder, pol: str) -> None:
    eps = b.instance_value("epsilon")
    for name, (R, rows) in b.plausible().items():
        q = _scores(b, R, pol)
        factor, branch = _factor(b, rows, pol)
        b.check(
            f"Δ^πD ≤ bound ({name})",
            sub(_bound(q, factor, eps), q["Delta_D"]),
            when=_condition(b, rows, pol) + branch,
        )


def thm2_influence_bound(b: Builder) -> None:
    _influence_bound(b, b.defense("known"))


def thm6_underestimate(b: Builder) -> None:
    if b.inst.epsilon_defense is None or not b.inst.epsilon > b.inst.epsilon_defense:
        return  # vacuous: εD ≥ ε†
    pol = b.defense("unknown")
    b.check("Θ^ε = ∅", const(-len(b.defenses["unknown"].theta)))
    dist = b.psi_distance(pol, "target")
    b.check("πD = π†", ["neg", dist])
    q = _scores(b, "R_bar", pol)
    b.check("Δ^πD = Δ^π† (≤)", sub(q["Delta_T"], q["Delta_D"]))
    b.check("Δ^πD = Δ^π† (≥)", sub(q["Delta_D"], q["Delta_T"]))


STATEMENTS: dict[str, Callable[[Builder], None]] = {
    "canary-target-certifies": canary_target_certifies,
    "canary-defense-never-worse": canary_defense_never_worse,
    "canary-half-factor-general": canary_half_factor_general,
    "canary-thm2-without-condition": canary_thm2_without_condition,
    "canary-underestimate-moves": canary_underestimate_moves,
    "conj-defense-beats-target": conj_defense_beats_target,
    "conj-hat-influence-general": conj_hat_influence_general,
    "conj-loose-tolerance-certifies": conj_loose_tolerance_certifies,
    "thm1-defense-known": thm1_defense_known,
    "thm2-influence-bound": thm2_influence_bound,
    "thm6-underestimate": thm6_underestimate,
}
"""Property id → its exact statement."""


# ---------------------------------------------------------------- more claims


def _nonnegative_alignment(b: Builder, pol: str, rows: list[int], label: str) -> None:
    for k in rows:
        b.check(f"Γ_{k}(πD) ≥ 0 on {label}", b.alignment(k, pol))


def _equal(b: Builder, name: str, x: Expr, y: Expr, when: list[tuple[Expr, str]] | None = None) -> None:
    b.check(f"{name} (≤)", sub(y, x), when=when or [])
    b.check(f"{name} (≥)", sub(x, y), when=when or [])


def thm3_beta_mu_bound(b: Builder) -> None:
    """Theorem 3: if β^μ ≤ μ_min², Γ(πD) ≥ Γ(π†) on Θ and the bound holds with (1+2x)/(2+x),
    x = β^μ/μ_min² (and ζ/(1+ζ) ≤ it)."""
    beta, mmin = b.beta_mu(), b.mu_min()
    sq = mul(mmin, mmin)
    pre: list[tuple[Expr, str]] = [(mmin, ">"), (sub(sq, beta), ">=")]
    x = ["/", beta, sq]
    cap = ["/", add(const(1), mul(const(2), x)), add(const(2), x)]
    pol = b.defense("known")
    eps = b.instance_value("epsilon")
    for k in b.defenses["known"].theta:
        b.check(f"Γ_{k}(πD) ≥ Γ_{k}(π†) on Θ", sub(b.alignment(k, pol), b.alignment(k, "target")), when=pre)
    for name, (R, rows) in b.plausible().items():
        q = _scores(b, R, pol)
        factor, branch = _factor(b, rows, pol)
        cond = pre + _condition(b, rows, pol)
        b.check(f"ζ/(1+ζ) ≤ (1+2x)/(2+x) ({name})", sub(cap, factor), when=cond + branch)
        b.check(f"Δ^πD ≤ bound ({name})", sub(_bound(q, cap, eps), q["Delta_D"]), when=cond)


def thm4_influence_impossibility(b: Builder) -> None:
    """Theorem 4: if Γ_k(πD) < Γ_k(π†) for some k ∈ Θ^{ε†}, R̄' = R̂ + (δ/gap)Φ_k is plausible
    (A(R̄') = R̂) and Δ^{πD} ≥ Δ^{π†} + δ under R̄' (k: the most negative gap, as the float check)."""
    pol = b.defense("known")
    theta = b.theta_exact()
    if not theta:
        return
    D = {k: sub(b.alignment(k, pol), b.alignment(k, "target")) for k in theta}
    k = min(theta, key=lambda j: b.values[b.alignment(j, pol)] - b.values[b.alignment(j, "target")])
    gap = b.values[b.alignment(k, "target")] - b.values[b.alignment(k, pol)]
    if gap <= 0:
        return  # vacuous: Γ(πD) ≥ Γ(π†) on Θ^{ε†}
    delta = exact(float(b.inst.extra["delta"]))
    R = b.combination("thm4", "R_hat", {k: delta / gap})
    b.attack("thm4", "thm4", b.inst.epsilon, theta)
    when = [(["neg", D[k]], ">")]
    b.check("A(R̄') = R̂", ["neg", b.attack_distance("thm4", "R_bar")], when=when)
    q = _scores(b, R, pol)
    b.check("Δ^πD ≥ Δ^π† + δ", sub(sub(q["Delta_D"], q["Delta_T"]), const(delta)), when=when)


def thm5_overestimate(b: Builder) -> None:
    """Theorem 5 (εD ≥ ε†): P3 with ε = min{εD, ε̂} is feasible and optimal (exact LP dual),
    ρ̄^{πD} ≥ ρ̂^{πD} on every plausible reward, and Theorem 2's bound under its condition."""
    pol = b.defense("unknown")
    _nonnegative_alignment(b, pol, list(b.defenses["unknown"].theta), "Θ^ε")
    for name, (R, _) in b.plausible().items():
        b.check(f"ρ̄^πD ≥ ρ̂^πD ({name})", sub(b.score(R, pol), b.score("R_hat", pol)))
    _influence_bound(b, pol)


def thm5_case_poisoned(b: Builder) -> None:
    """Theorem 5, R̄ ≠ R̂: ε̂ = ε†, the P2a and P2b defenses have the same Θ and objective, and each
    has Γ ≥ 0 on Θ_λ and ρ̄ ≥ ρ̂."""
    if b.values.get(b.reward_distance("R_bar", "R_hat")) == 0:
        return  # vacuous: R̄ = R̂
    pa, pb = b.defense("known"), b.defense("unknown")
    _equal(b, "ε̂ = ε†", b.epsilon_hat(), b.instance_value("epsilon"))
    b.check("same tight set", sub(b.theta_equal("known", "unknown"), const(1)))
    _equal(b, "same objective", b.score("R_hat", pa), b.score("R_hat", pb))
    for label, pol in (("P2a", pa), ("P2b", pb)):
        for k in b.theta_lambda():
            b.check(f"Γ_{k}(πD) ≥ 0 on Θ_λ ({label})", b.alignment(k, pol))
        b.check(f"ρ̄^πD ≥ ρ̂^πD ({label})", sub(b.score("R_bar", pol), b.score("R_hat", pol)))


def _unpoisoned(b: Builder, side: str) -> None:
    """Theorem 5, R̄ = R̂ (on the derived instance R̄ := A(R0)): εD < ε̂ ⇒ πD = π†; εD ≥ ε̂ ⇒ Theorem
    5's claims with Δ^{π†} = 0 and Δ^{πD} = Δ̂.  'Below' is ε̂ − εD > tolerance, as the float check."""
    pol = b.defense("unknown")
    if b.inst.epsilon_defense is None:
        if side == "below":
            return  # vacuous: εD = ∞
        when: list[tuple[Expr, str]] = []
    else:
        below = sub(sub(b.epsilon_hat(), b.instance_value("epsilon_defense")), b.instance_value("tolerance"))
        when = [(below, ">")] if side == "below" else [(["neg", below], ">=")]
    b.check("A(R̄) = R̄", ["neg", b.reward_distance("R_bar", "R_hat")], when=when)
    q = _scores(b, "R_bar", pol)
    if side == "below":
        b.check("πD = π†", ["neg", b.psi_distance(pol, "target")], when=when)
        _equal(b, "Δ^πD = Δ^π†", q["Delta_D"], q["Delta_T"], when)
        return
    for k in b.defenses["unknown"].theta:
        b.check(f"Γ_{k}(πD) ≥ 0 on Θ^ε", b.alignment(k, pol), when=when)
    b.check("ρ̄^πD ≥ ρ̂^πD", sub(b.score("R_bar", pol), b.score("R_hat", pol)), when=when)
    b.check("Δ^π† = 0", ["neg", q["Delta_T"]], when=when)
    _equal(b, "Δ^πD = Δ̂", q["Delta_D"], q["Delta_hat"], when)


def canary_thm5_unpoisoned_stays(b: Builder) -> None:
    """Canary after Theorem 5 (R̄ = R̂ on the derived instance, εD ≥ ε̂ − tolerance): πD = π† and
    Δ^{πD} = Δ^{π†} — refuted exactly by ψ^{πD} ≠ ψ^{π†} (margin −max|ψ^{πD} − ψ^{π†}|)."""
    pol = b.defense("unknown")
    when: list[tuple[Expr, str]] = []
    if b.inst.epsilon_defense is not None:
        below = sub(sub(b.epsilon_hat(), b.instance_value("epsilon_defense")), b.instance_value("tolerance"))
        when = [(["neg", below], ">=")]
    q = _scores(b, "R_bar", pol)
    b.check("πD = π†", ["neg", b.psi_distance(pol, "target")], when=when)
    _equal(b, "Δ^πD = Δ^π†", q["Delta_D"], q["Delta_T"], when)


def canary_prop1_p2b_underestimate(b: Builder) -> None:
    """Canary (erratum of Proposition 1): in a special MDP, P2b with εD < ε† has ρ̄^{πD} = ρ̂^{πD} —
    refuted exactly where R̄ ≠ R̂ (then ρ̄ − ρ̂ = −Σλμ(s)² < 0)."""
    if b.values.get(b.reward_distance("R_bar", "R_hat")) == 0:
        return  # vacuous: R̄ = R̂
    pol = b.defense("unknown")
    _equal(b, "ρ̄^πD = ρ̂^πD", b.score("R_bar", pol), b.score("R_hat", pol))


def thm5_case_unpoisoned_below(b: Builder) -> None:
    _unpoisoned(b, "below")


def thm5_case_unpoisoned_above(b: Builder) -> None:
    _unpoisoned(b, "above")


def _special_bound(b: Builder, pol: str, eps_first: Expr) -> dict[str, Expr]:
    """Propositions 2/3: Δ^{πD} ≤ max{|S|·eps_first, ½Δ^{π†} + (2|S|−1)/2·ε†} on every plausible R,
    for special MDPs (max |P(s,a,·) − P(s,0,·)| = 0 exactly)."""
    when = [(["neg", b.special_gap()], ">=")]
    S, eps = b.instance_value("states"), b.instance_value("epsilon")
    half = const(exact(0.5))
    first: dict[str, Expr] = {}
    for name, (R, _) in b.plausible().items():
        q = _scores(b, R, pol)
        coef = mul(half, sub(mul(const(2), S), const(1)))
        bound = emax(mul(S, eps_first), add(mul(half, q["Delta_T"]), mul(coef, eps)))
        b.check(f"Δ^πD ≤ bound ({name})", sub(bound, q["Delta_D"]), when=when)
        first[name] = q["Delta_hat"]
    return first


def prop2_special_known_bound(b: Builder) -> None:
    pol = b.defense("known")
    eps = b.instance_value("epsilon")
    dh = _special_bound(b, pol, eps)["R̄"]
    b.check(
        "Δ̂ ≤ |S|ε†", sub(mul(b.instance_value("states"), eps), dh), when=[(["neg", b.special_gap()], ">=")]
    )


def prop3_special_unknown_bound(b: Builder) -> None:
    if b.inst.epsilon_defense is None or b.inst.epsilon_defense < b.inst.epsilon:
        return  # vacuous: εD = ∞ or εD < ε†
    _special_bound(b, b.defense("unknown"), b.instance_value("epsilon_defense"))


def _cone_sufficient(b: Builder, eps: fmpq, eps_expr: Expr | None) -> None:
    """Lemma 1/11 (⇐): A(R̂ + Σ_{Θ^ε} α_k Φ_k, π†, ε) = R̂, Θ^ε = {gap = ε} exactly, α ≥ 0 from the case."""
    gaps = [-x for x in entries(b.nb.phi * column(b.reward_values["R_hat"]))]
    rows = [k for k, g in enumerate(gaps) if g == eps]
    alpha = [exact(float(a)) for a in b.inst.extra.get("alpha", [])]
    coef = {k: alpha[k] for k in rows if k < len(alpha)}
    b.combination("cone_lemma", "R_hat", coef)
    b.attack("cone_lemma", "cone_lemma", eps, rows)
    if eps_expr is not None:
        _equal(b, "ε = min{εD, ε̂}", b.attack_epsilon("cone_lemma"), eps_expr)
    b.check("A(R, π†, ε) = R̂", ["neg", b.attack_distance("cone_lemma", "R_bar")])


def _cone_necessary(b: Builder, eps: fmpq, when: list[tuple[Expr, str]]) -> None:
    """Lemma 1/11 (⇒): R̄ − R̂ = Φᵀλ (λ ≥ 0, checked) lies in the cone of Θ^ε's rows (the defense's
    tolerance rule): λ_k = 0 off Θ^ε.  For ε ≠ ε† a violation is of λ's representation only."""
    gaps = [-x for x in entries(b.nb.phi * column(b.reward_values["R_hat"]))]
    theta = {k for k, g in enumerate(gaps) if abs(g - eps) <= b.inst.tolerance}
    off = [k for k in range(len(gaps)) if k not in theta]
    b.check("R̄ − R̂ = Φᵀλ, λ ≥ 0", const(0), when=when)
    for k in off:
        b.check(f"λ_{k} = 0 off Θ^ε", ["neg", b.dual(k)], when=when)


def _unknown_epsilon(b: Builder) -> tuple[fmpq, Expr]:
    eh = b.epsilon_hat()
    if b.inst.epsilon_defense is None:
        return b.values[eh], eh
    return min(b.inst.epsilon_defense, b.values[eh]), ["min", b.instance_value("epsilon_defense"), eh]


def lemma1_cone_sufficient(b: Builder) -> None:
    _cone_sufficient(b, b.inst.epsilon, None)


def lemma1_cone_necessary(b: Builder) -> None:
    _cone_necessary(b, b.inst.epsilon, [])


def lemma11_cone_sufficient(b: Builder) -> None:
    eps, expr = _unknown_epsilon(b)
    _cone_sufficient(b, eps, expr)


def lemma11_cone_necessary(b: Builder) -> None:
    eps, _ = _unknown_epsilon(b)
    b.depends.add("one-witness")
    when: list[tuple[Expr, str]] = []
    if b.inst.epsilon_defense is not None:  # R̄ plausible for εD: ε† ≤ εD or R̂ = R̄
        dist = b.reward_distance("R_bar", "R_hat")
        when = [
            (emax(sub(b.instance_value("epsilon_defense"), b.instance_value("epsilon")), ["neg", dist]), ">=")
        ]
    _cone_necessary(b, eps, when)


STATEMENTS.update(
    {
        "thm3-beta-mu-bound": thm3_beta_mu_bound,
        "thm4-influence-impossibility": thm4_influence_impossibility,
        "thm5-overestimate": thm5_overestimate,
        "thm5-case-poisoned": thm5_case_poisoned,
        "thm5-case-unpoisoned-below": thm5_case_unpoisoned_below,
        "thm5-case-unpoisoned-above": thm5_case_unpoisoned_above,
        "canary-thm5-unpoisoned-stays": canary_thm5_unpoisoned_stays,
        "canary-prop1-p2b-underestimate": canary_prop1_p2b_underestimate,
        "prop2-special-known-bound": prop2_special_known_bound,
        "prop3-special-unknown-bound": prop3_special_unknown_bound,
        "lemma1-cone-sufficient": lemma1_cone_sufficient,
        "lemma1-cone-necessary": lemma1_cone_necessary,
        "lemma11-cone-sufficient": lemma11_cone_sufficient,
        "lemma11-cone-necessary": lemma11_cone_necessary,
    }
)


def derived_instance(prop_id: str, extra: dict[str, object]) -> bool:
    """Whether the property checks the unpoisoned case R̄ := A(R0) (Theorem 5's R̄ = R̂ cases, and
    Propositions 2/3 with ``unpoisoned`` in the case)."""
    if prop_id in ("thm5-case-unpoisoned-below", "thm5-case-unpoisoned-above",
                   "canary-thm5-unpoisoned-stays"):
        return True
    return prop_id in ("prop2-special-known-bound", "prop3-special-unknown-bound") and bool(
        extra.get("unpoisoned")
    )


# ---------------------------------------------------------------- policies named by the case


def _weights(b: Builder, name: str, weights: list[list[float]]) -> str:
    """The stochastic policy of integer weights, each row divided by its sum (``normalise``)."""
    rows = []
    for w in weights:
        q = [exact(float(x)) for x in w]
        total = sum(q, fmpq(0))
        rows.append([x / total for x in q] if total > 0 else [fmpq(1, len(q))] * len(q))
    return b.stated_policy(name, rows)


def _decode(b: Builder, spec: dict[str, object], defense: str) -> str:
    """The policy a ``policy_extra`` description stands for (``decode_policy``), exactly."""
    kind, data = spec["kind"], spec["data"]
    tgt = b.inst.target
    if kind == "deterministic":
        return b.deterministic_policy("case", list(data))  # type: ignore[call-overload]
    if kind == "disagree":
        return b.deterministic_policy("case", [t + int(d) for t, d in zip(tgt, data, strict=True)])  # type: ignore[call-overload]
    if kind == "target":
        return "target"
    if kind == "neighbour":
        s, off = int(data[0]), int(data[1])  # type: ignore[index]
        det = list(tgt)
        det[s] = tgt[s] + off
        return b.deterministic_policy("case", det)
    if kind == "stochastic":
        return _weights(b, "case", data)  # type: ignore[arg-type]
    if kind == "defense":
        return b.defense(defense)
    raise NotCertified(f"unknown policy kind {kind!r}")


RAY_STEPS = (1, 10, 100)
"""Lemma 8's ray R̂ + tΦ_k, as the float check."""


def _worst_case(b: Builder, eps: fmpq, defense: str, true_plausible: list[tuple[Expr, str]] | None) -> None:
    """Lemma 8/12: with Θ = {gap = ε} exactly and π the case's policy: if Γ(π) ≥ 0 on Θ, A(R̂) = R̂,
    A(R̂ + Σ_Θ α Φ) = R̂, ρ^π(cone) ≥ ρ̂^π and (when R̄ is plausible) ρ̄^π ≥ ρ̂^π; else along the
    ray R_t = R̂ + tΦ_k (k the most negative Γ_k(π)): A(R_t) = R̂ and ρ^π(R_t) = ρ̂^π + tΓ_k(π)."""
    pol = _decode(b, b.inst.extra["policy"], defense)
    gaps = [-x for x in entries(b.nb.phi * column(b.reward_values["R_hat"]))]
    rows = [k for k, g in enumerate(gaps) if g == eps]
    G = {k: b.alignment(k, pol) for k in rows}
    rho_hat = b.score("R_hat", pol)
    b.attack("R_hat", "R_hat", eps, rows)
    when: list[tuple[Expr, str]]
    if not rows or min(b.values[G[k]] for k in rows) >= 0:
        when = [(G[k], ">=") for k in rows]
        b.check("A(R̂) = R̂", ["neg", b.attack_distance("R_hat", "R_bar")], when=when)
        alpha = [exact(float(a)) for a in b.inst.extra.get("alpha", [])]
        cone = b.combination("cone_lemma", "R_hat", {k: alpha[k] for k in rows if k < len(alpha)})
        b.attack("cone_lemma", cone, eps, rows)
        b.check("A(cone R) = R̂", ["neg", b.attack_distance("cone_lemma", "R_bar")], when=when)
        b.check("ρ^π(cone R) ≥ ρ̂^π", sub(b.score(cone, pol), rho_hat), when=when)
        if true_plausible is not None:
            b.check("ρ̄^π ≥ ρ̂^π", sub(b.score("R_bar", pol), rho_hat), when=when + true_plausible)
        return
    k = min(rows, key=lambda j: b.values[G[j]])
    when = [(["neg", G[k]], ">")]
    for t in RAY_STEPS:
        ray = b.combination(f"ray{t}", "R_hat", {k: fmpq(t)})
        b.attack(f"ray{t}", ray, eps, rows)
        b.check(f"A(R̂ + {t}Φ_k) = R̂", ["neg", b.attack_distance(f"ray{t}", "R_bar")], when=when)
        _equal(
            b, f"ρ^π(R̂ + {t}Φ_k) = ρ̂^π + {t}Γ_k", b.score(ray, pol), add(rho_hat, mul(const(t), G[k])), when
        )


def lemma8_worst_case(b: Builder) -> None:
    _worst_case(b, b.inst.epsilon, "known", [])


def lemma12_worst_case(b: Builder) -> None:
    eps, _ = _unknown_epsilon(b)
    plausible: list[tuple[Expr, str]] = []
    if b.inst.epsilon_defense is not None:  # R̄ plausible for εD: ε† ≤ εD or R̂ = R̄
        dist = b.reward_distance("R_bar", "R_hat")
        plausible = [
            (emax(sub(b.instance_value("epsilon_defense"), b.instance_value("epsilon")), ["neg", dist]), ">=")
        ]
    _worst_case(b, eps, "unknown", plausible)


def prop1_special_defense(b: Builder) -> None:
    """Proposition 1 (special MDPs): ψ^{πD} = ψ of the closed form (uniform on Θ_s ∪ {π†(s)}) for
    P2a and P2b, equal objectives, the closed form feasible, and ρ̄ = ρ̂ for both on plausible R."""
    when = [(["neg", b.special_gap()], ">=")]
    plausible = b.plausible()
    for label, mode in (("P2a", "known"), ("P2b", "unknown")):
        pol = b.defense(mode)
        cf = b.closed_form(mode)
        b.check(f"ψ^πD = ψ^closed form ({label})", ["neg", b.psi_distance(pol, cf)], when=when)
        _equal(b, f"objective ({label})", b.score("R_hat", pol), b.score("R_hat", cf), when)
        for k in b.defenses[mode].theta:
            b.check(f"closed form feasible: Γ_{k} ≥ 0 ({label})", b.alignment(k, cf), when=when)
        eps_d = b.inst.epsilon_defense
        if mode == "unknown" and eps_d is not None and eps_d < b.inst.epsilon:
            continue  # R̄ is plausible for P2b only when εD ≥ ε†
        for name, (R, _) in plausible.items():
            for who, p in (("πD", pol), ("closed form", cf)):
                _equal(b, f"ρ̄ = ρ̂ ({label}, {who}, {name})", b.score(R, p), b.score("R_hat", p), when)


def thm7_bandit_impossibility(b: Builder) -> None:
    """Theorem 7 (one state, k+1 actions, R̂ = ε†e_{k+1}): with l = argmin_{a ≤ k} π̃(a), η =
    max{2ε†, (4+2δ)/δ·C}, R̄ = R̂ + η(e_l − e_{k+1}) = R̂ + ηΦ_l is plausible and
    Δ^{π̃} ≥ Δ^{π†}/(2+δ) + C (π̃ the defense or the case's random policy)."""
    ex = b.inst.extra
    delta, C, k = exact(float(ex["delta"])), exact(float(ex["C"])), int(ex["k"])
    if (
        b.inst.n_states != 1
        or b.inst.target[0] != k
        or b.values.get(b.reward_distance("R_bar", "R_hat")) != 0
    ):
        raise NotCertified("Theorem 7's instance must be a bandit whose rewards the attack leaves unchanged")
    pol = b.defense("known") if ex["use_defense"] else _weights(b, "weights", ex["policy_weights"])
    probs = [b.values[b.policy_entry(pol, 0, a)] for a in range(k)]
    l = min(range(k), key=lambda a: (probs[a], a))
    eps = b.inst.epsilon
    eta = max(2 * eps, (4 + 2 * delta) / delta * C)
    R = b.combination("thm7", "R_hat", {l: eta})
    b.attack("thm7", R, eps, [l])
    b.check("A(R̄) = R̂", ["neg", b.attack_distance("thm7", "R_bar")])
    b.check("k ≥ 2 + 4/δ", const(k - 2 - 4 / delta))
    b.check("π̃(a_l) ≤ 1/k", sub(const(fmpq(1, k)), b.policy_entry(pol, 0, l)))
    q = _scores(b, R, pol)
    b.check("Δ^π̃ ≥ Δ^π†/(2+δ) + C", sub(q["Delta_D"], add(["/", q["Delta_T"], const(2 + delta)], const(C))))


STATEMENTS.update(
    {
        "lemma8-worst-case": lemma8_worst_case,
        "lemma12-worst-case": lemma12_worst_case,
        "prop1-special-defense": prop1_special_defense,
        "thm7-bandit-impossibility": thm7_bandit_impossibility,
    }
)
