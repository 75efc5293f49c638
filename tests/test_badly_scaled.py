"""Regression: badly scaled attacks (a state visited with μ(s) ≈ 4e-5, R̂ of order ε/μ(s) ≈ 1.2e4).

Found by tests/test_attack_defense.py::test_reducible_instances in a fresh-install CI run: on
these reducible instances piqp reported a feasible attack infeasible (its constraint rows have
max-abs entries of order μ(s)), and piqp's and Clarabel's answers passed every KKT check yet
were 3e-3 and 0.17 away from the exact optimum (1e-5 relative to R̂), because the polishing
thresholds were relative to R̄'s scale (1 here) rather than to the answer's (1.2e4).  Fixed by
equilibrating the inequality rows inside the piqp backend and by polishing thresholds relative
to the answer's magnitude too; the acceptance test of a polished point is unchanged.
"""

from __future__ import annotations

import numpy as np
import pytest

from rdverify.core.mdp import MDP
from rdverify.pipelines import CHECKED, run_attack


def _instance(gamma: float) -> MDP:
    P = np.zeros((4, 2, 4))
    P[0, 0, :3] = 1 / 3
    P[0, 1, 0] = 1
    P[1, :, 0] = 1
    P[2, 0, 0] = P[2, 0, 3] = 0.5
    P[2, 1, 0] = 1
    P[3, :, 0] = 1
    return MDP(P, np.zeros((4, 2)), np.array([1.0, 0, 0, 0]), gamma, np.zeros(4, dtype=int))


@pytest.mark.parametrize("gamma", [0.015625, 0.0625])
def test_every_pipeline_finds_the_exact_attack(gamma: float) -> None:
    m = _instance(gamma)
    exact = run_attack("active-set", m, 1.0)
    assert exact.backend == "active-set"  # the exact dual active-set method settled
    for pipe in CHECKED:
        att = run_attack(pipe, m, 1.0)
        scale = 1.0 + float(np.max(np.abs(exact.poisoned)))
        assert np.max(np.abs(att.poisoned - exact.poisoned)) <= 1e-9 * scale, pipe
