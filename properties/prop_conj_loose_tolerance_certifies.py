"""Conjecture: the defense with the loose tight-set tolerance 1e-1 (πD+ of Figure 3) still
certifies its true score, ρ̄^{πD+} ≥ ρ̂^{πD+}, for εD ≥ ε† and in the known-parameter mode.

Open in the paper: Theorem 1/5 are stated for the exact Θ; Section 6 uses 1e-4 and 1e-1 without a
guarantee.  Argument for: a larger tolerance only adds constraints Γ ≥ 0, and Θ^{1e-1} ⊇ Θ_λ as
long as ε = min{εD, ε̂} is within 1e-1 of ε† (it equals ε† when R̄ ≠ R̂ and εD ≥ ε†), so the
certificate ρ̄ − ρ̂ = Σ_{Θ_λ} λ Γ(πD+) ≥ 0 survives.  Hunted on R̄ and Lemma-1 plausible R.

Fidelity: a conjecture (open in the paper): hunted, reported, never a CI failure.
"""

from __future__ import annotations

import numpy as np
from hypothesis import given
from rdverify.properties.prop_thm_common import (
    all_hold,
    certificate_tol,
    plausible_coefficients,
    plausible_rewards,
    policy_psi,
)
from rdverify.strategies import cases
from rdverify.strategies.theorems import cone

from rdverify.suite.case import Case
from rdverify.suite.property import Kind, Property, register
from rdverify.suite.runner import check_example, property_test

LOOSE = 1e-1

PROPERTY = register(
    Property(
        id="conj-loose-tolerance-certifies",
        claim="Theorem 5 (conjecture)",
        label="thm.overestimate_attack_param",
        statement="with tight-set tolerance 1e-1 (εD ≥ ε† or known ε†): ρ̄^{πD+} ≥ ρ̂^{πD+}",
        kind=Kind.CONJECTURE,
        strategy=lambda: cases(target="any", defense="over", extra=cone),
        check=lambda case, ctx: check(case, ctx),
        module=__name__,
    )
)


def check(case, ctx):
    att = ctx.attack()
    poisoned = att.poisoned_mdp
    checks, values = {}, {}
    for mode, known in (("unknown", False), ("known", True)):
        dfn = ctx.defense(known=known, tolerance=LOOSE)
        psi = policy_psi(poisoned, dfn)
        rho_hat = float(np.sum(psi * poisoned.R))
        values[f"theta[{mode}]"] = len(dfn.tight_rows)
        coefs = plausible_coefficients(case, att, ctx.accuracy)
        for name, (R, _) in plausible_rewards(case, att, ctx.accuracy).items():
            # ρ_R − ρ̂ = Σ c_k Γ_k + ⟨ψ, r⟩: in those units (certificate_tol)
            c_tol = certificate_tol(ctx.accuracy, att, R, coefs[name], case.epsilon)
            checks[f"ρ̄ ≥ ρ̂ ({mode}, {name})"] = (float(np.sum(psi * R)) - rho_hat, c_tol)
    return all_hold(checks, values)


@property_test(PROPERTY)
@given(PROPERTY.strategy())
def test_conj_loose_tolerance_certifies(case: Case) -> None:
    check_example(PROPERTY, case)
