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

from rdverify.exact.quantities import Builder, Expr, add, const, emax, mul, sub
from rdverify.exact.rational import exact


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
    0 if Θ = ∅; 1 if some D_k ≤ 0 (ζ = ∞); else max_k N_k/(N_k + D_k), N_k = max Γ_k − Γ_k(πD)."""
    if not rows:
        return const(0), []
    D = {k: sub(b.alignment(k, policy), b.alignment(k, "target")) for k in rows}
    values = {k: b.values[b.alignment(k, policy)] - b.values[b.alignment(k, "target")] for k in rows}
    low = min(rows, key=lambda k: values[k])
    if values[low] <= 0:
        return const(1), [(["neg", D[low]], ">=")]
    N = {k: sub(b.max_alignment(k), b.alignment(k, policy)) for k in rows}
    return emax(*(["/", N[k], add(N[k], D[k])] for k in rows)), [(D[k], ">") for k in rows]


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
