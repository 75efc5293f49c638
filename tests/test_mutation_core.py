"""Tests that kill mutants of the numerical core the other fast tests let live (docs/power.md).

Each names the behaviour a surviving mutant of ``mutmut run`` changed.
"""

from __future__ import annotations

import math
import warnings

import numpy as np

from rdverify.core.influence import max_alignment, zeta, zeta_factor
from rdverify.core.mdp import MDP
from rdverify.core.neighbour import neighbours


def _bandit() -> tuple[MDP, object]:
    mdp = MDP(np.ones((1, 3, 1)), [[0.0, 0.0, 0.1]], [1.0], 0.9, target=[2])
    return mdp, neighbours(mdp, mdp.target)


def test_max_alignment_of_no_rows_is_empty() -> None:
    mdp, nb = _bandit()
    out = max_alignment(mdp, nb, np.zeros(0, dtype=np.int64))
    assert out.shape == (0,)


def test_zeta_is_infinite_when_the_condition_fails_on_a_row() -> None:
    """D_k = Γ(πD) − Γ(π†) < 0 on a tight row: ζ = ∞ (factor 1), never a negative ratio."""
    mdp, nb = _bandit()
    # Γ_0(π†) = −1 is the least Γ_0 of any policy, so D < 0 needs a ψ beyond the policies' set
    # (zeta is a function of any ψ; the Theorem 2 property calls it with D ≥ −1e-9 as well)
    psi = np.array([[-0.1, 0.0, 1.1]])
    assert zeta(mdp, nb, np.array([0, 1]), psi) == math.inf
    assert zeta_factor(mdp, nb, np.array([0, 1]), psi) == 1.0


def test_zeta_infinity_is_the_convention_not_a_division_by_zero() -> None:
    """Γ(πD) = Γ(π†) exactly: ζ = ∞ is decided before dividing (no divide-by-zero warning)."""
    mdp, nb = _bandit()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert zeta(mdp, nb, np.array([0, 1]), nb.psi_target) == math.inf
