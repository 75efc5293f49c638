"""ζ of Theorem 2 (with Remark zeta_infinity), β^μ and μ_min against brute force on tiny MDPs."""

from __future__ import annotations

import math

import numpy as np

from rdverify.core.influence import beta_mu, mu_min, zeta, zeta_factor
from rdverify.core.neighbour import neighbours
from rdverify.core.occupancy import occupancy, state_occupancy
from rdverify.core.policy import all_deterministic
from rdverify.envs.paper import chain
from rdverify.pipelines.attack import attack
from rdverify.pipelines.defense import defend


def _chain_defense():
    m = chain(4)
    att = attack(m, 0.1)
    return att, defend(att.poisoned_mdp, epsilon_known=0.1)


def test_zeta_matches_enumeration_over_deterministic_policies() -> None:
    att, d = _chain_defense()
    pm, nb, rows = att.poisoned_mdp, d.nb, d.tight_rows
    assert len(rows) > 0
    phi = np.asarray(nb.phi)[rows]
    g_d = phi @ d.psi.ravel()
    g_t = phi @ nb.psi_target.ravel()
    best = -math.inf
    for pi in all_deterministic(pm.n_states, pm.n_actions):
        g_pi = phi @ occupancy(pm, pi).ravel()
        best = max(best, float(np.max((g_pi - g_d) / (g_d - g_t))))
    z = zeta(pm, nb, rows, d.psi)
    assert math.isclose(z, best, rel_tol=1e-9, abs_tol=1e-12)
    assert math.isclose(zeta_factor(pm, nb, rows, d.psi), z / (1 + z), rel_tol=1e-9)


def test_zeta_is_zero_on_an_empty_tight_set() -> None:
    att, d = _chain_defense()
    empty = np.zeros(0, dtype=np.int64)
    assert zeta(att.poisoned_mdp, d.nb, empty, d.psi) == 0.0
    assert zeta_factor(att.poisoned_mdp, d.nb, empty, d.psi) == 0.0


def test_zeta_infinity_convention_when_the_defense_equals_the_target() -> None:
    """Γ(πD) = Γ(π†) on a tight pair (here πD := π†): ζ = +∞ and ζ/(1+ζ) = 1 (remark.zeta_infinity)."""
    att, d = _chain_defense()
    psi_target = d.nb.psi_target
    assert zeta(att.poisoned_mdp, d.nb, d.tight_rows, psi_target) == math.inf
    assert zeta_factor(att.poisoned_mdp, d.nb, d.tight_rows, psi_target) == 1.0


def test_beta_mu_and_mu_min_match_enumeration() -> None:
    m = chain(4)
    nb = neighbours(m, m.target)
    mu_t = state_occupancy(m, m.target)
    brute_beta = 0.0
    for s, a in nb.pairs:
        pi = m.target.copy()
        pi[s] = a
        brute_beta = max(brute_beta, float(np.max(np.abs(state_occupancy(m, pi) - mu_t))))
    assert math.isclose(beta_mu(nb), brute_beta, rel_tol=1e-10)
    brute_min = min(float(state_occupancy(m, pi).min()) for pi in all_deterministic(4, 2))
    assert math.isclose(mu_min(m), brute_min, rel_tol=1e-10)
