"""Lemma 10 (lm.zeta_ge_0): under Theorem 2's condition, ζ ≥ 0.

Condition (Eq. attack_influence_condition): Γ_{s,a}(πD) ≥ Γ_{s,a}(π†) for all (s,a) ∈ Θ^{ε†},
πD the known-parameter defense (P2a).  ζ = max_{(s,a)∈Θ, π det} (Γ(π) − Γ(πD))/(Γ(πD) − Γ(π†))
(0 if Θ = ∅, +∞ when a denominator vanishes, Remark zeta_infinity), from rdverify.core.influence.zeta.
Checked: ζ ≥ 0, and the proof's content — for every (s,a) ∈ Θ the numerator max_π Γ(π) − Γ(πD)
is ≥ 0.  Computed by policy iteration alone that numerator cannot fail (it holds whenever policy
iteration returns a true maximum), so on MDPs with at most ``ENUMERATION_LIMIT`` deterministic
policies the maximum is also taken by enumerating every deterministic policy: the policy
iteration maximum must equal it, and the enumerated numerator must be ≥ 0 (Γ is linear in ψ,
so no stochastic πD beats every deterministic policy).  Θ is the tight set the attack certifies
(complementary slackness); the defense's tolerance-based one is compared (near-degenerate).

Tolerances: Γ, the numerators and the condition Γ(πD) ≥ Γ(π†) in units of μ^{π†}(s)²
(``alignment_tolerance``); ζ ≥ 0 exactly (``zeta`` clips rounding-level negative numerators, so
what can fail is the numerators, checked before the clip).

Fidelity: the claim in full; the enumeration (what makes it falsifiable) only on MDPs with
A^S ≤ 1024 (branch "enumerated"); larger ones are checked through policy iteration only.
"""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given
from rdverify.strategies import cases
from rdverify.strategies.plausible import certified_tight_rows, near_degenerate

from rdverify.core.influence import max_alignment, zeta, zeta_terms
from rdverify.core.neighbour import alignment
from rdverify.core.occupancy import occupancy, state_occupancies
from rdverify.core.policy import all_deterministic
from rdverify.core.tolerances import alignment_tolerance
from rdverify.suite.case import Case
from rdverify.suite.property import Kind, Property, holds, register, vacuous
from rdverify.suite.runner import check_example, property_test

ENUMERATION_LIMIT = 1024
"""Enumerate every deterministic policy when there are at most this many (A^S)."""


def enumerated_max_alignment(mdp, nb, rows: np.ndarray) -> np.ndarray | None:
    """max over every deterministic π of Γ_k(π), k ∈ rows, by enumeration (None: too many)."""
    S, A = mdp.n_states, mdp.n_actions
    if A**S > ENUMERATION_LIMIT:
        return None
    pols = np.array(list(all_deterministic(S, A)), dtype=np.int64)  # (P, S)
    mus = state_occupancies(mdp, pols)  # (P, S)
    phi = np.asarray(nb.phi)[rows].reshape(len(rows), S, A)
    picked = phi[:, np.arange(S)[None, :], pols]  # (K, P, S): Φ_k(s, π(s))
    return np.max(np.sum(picked * mus[None], axis=2), axis=1)


def check(case, ctx):
    att = ctx.attack()
    d = ctx.defense(known=True)
    poisoned, nb = att.poisoned_mdp, att.nb
    rows = certified_tight_rows(att, case.epsilon, ctx.accuracy)
    psi_d = occupancy(poisoned, d.policy)
    G_d = alignment(nb, psi_d)[rows]
    G_t = alignment(nb, nb.psi_target)[rows]
    # Γ, the numerators N_k and the denominators D_k are in units of μ^{π†}(s)² (alignment_tolerance)
    g_tol = alignment_tolerance(ctx.accuracy, nb.mu_target[[nb.pairs[k][0] for k in rows]])
    values = {"tight_set": [list(nb.pairs[k]) for k in rows], "alignment_defense": G_d.tolist(),
              "alignment_target": G_t.tolist(), "alignment_tolerance": g_tol.tolist(),
              "near_degenerate": near_degenerate(att, case.epsilon, case.tolerance, ctx.accuracy)}
    if rows.size and float(np.min(G_d - G_t + g_tol)) < 0:
        return vacuous("Theorem 2's condition fails", values)
    z = zeta(poisoned, nb, rows, psi_d)
    values["zeta"] = z
    if rows.size == 0:
        return holds(z, 0.0, values, "Θ empty: ζ = 0")  # ζ = 0.0 exactly
    N, D = zeta_terms(poisoned, nb, rows, psi_d)
    values.update({"numerators": N.tolist(), "denominators": D.tolist()})
    # ζ itself is ≥ 0 by construction (rdverify.core.influence.zeta takes max(N, 0)): what can
    # fail is N_k ≥ 0, in μ(s)² units
    margin = min(float(np.min(N + g_tol)), z if math.isfinite(z) else math.inf)
    branch = "ζ = ∞" if math.isinf(z) else "condition holds, ζ finite"
    enum = enumerated_max_alignment(poisoned, nb, rows)
    if enum is not None:
        values["enumerated_max"] = enum.tolist()
        margin = min(margin,
                     float(np.min(enum - G_d + g_tol)),  # numerator by enumeration ≥ 0
                     float(np.min(g_tol - np.abs(enum - max_alignment(poisoned, nb, rows)))))
        return holds(margin, 0.0, values, branch + ", enumerated")
    return holds(margin, 0.0, values, branch)


PROPERTY = register(
    Property(
        id="lemma10-zeta-nonneg",
        claim="Lemma 10",
        label="lm.zeta_ge_0",
        statement="if Γ(πD) ≥ Γ(π†) on Θ^{ε†}, then ζ ≥ 0 (every numerator max_π Γ(π) − Γ(πD) ≥ 0)",
        kind=Kind.CLAIM,
        strategy=lambda: cases(),
        check=lambda case, ctx: check(case, ctx),
        conditional=True,
        module=__name__,
    )
)

@property_test(PROPERTY)
@given(PROPERTY.strategy())
def test_lemma10_zeta_nonneg(case: Case) -> None:
    check_example(PROPERTY, case)
