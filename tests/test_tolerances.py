"""The tolerances in the quantities' own units (rdverify/core/tolerances.py, issue 15 item 2)."""

from __future__ import annotations

import numpy as np

from rdverify.core.tolerances import (
    DEFAULT,
    alignment_tolerance,
    certificate_tolerance,
    distance_tolerance,
    score_tolerance,
)


def test_alignment_tolerance_is_relative_to_mu_squared() -> None:
    tol = alignment_tolerance(DEFAULT, np.array([1e-2, 0.5]))
    assert np.allclose(tol, DEFAULT.verify(1.0) * np.array([1e-4, 0.25]))
    assert tol[0] < 1e-6 * 1e-4 * 1.01  # a Γ error of 1e-6 where μ(s)² = 1e-4 is far outside it


def test_score_tolerance_is_relative_to_the_reward_range() -> None:
    R = np.array([[-2.0, 2.0], [0.5, 1.0]])
    assert score_tolerance(DEFAULT, R) < 1e-5 < DEFAULT.claim(1 + 2.0)  # the old one let 1e-5 through
    assert score_tolerance(DEFAULT, 10 * R) > 9 * score_tolerance(DEFAULT, R)
    assert 0 < score_tolerance(DEFAULT, np.ones((2, 2))) < 1e-8  # constant R: roundoff only


def test_certificate_tolerance_does_not_grow_with_the_cone_scale() -> None:
    R_hat = np.array([[0.0, 1.0]])
    small = certificate_tolerance(DEFAULT, R_hat, np.array([1.0]), np.array([0.1]))
    large = certificate_tolerance(DEFAULT, R_hat, np.array([100.0]), np.array([0.1]))
    assert large < 1e-5  # Σ c Γ_tol with Γ_tol = 1e-6·μ² = 1e-8: 1e-6 for c = 100
    assert abs((large - small) - 99.0 * float(alignment_tolerance(DEFAULT, np.array([0.1]))[0])) < 1e-18
    assert DEFAULT.claim(1 + 100.0) > 1e-3 * 0.9  # what the claim tolerance at max|R| would have been


def test_distance_tolerance_is_relative_to_the_norm() -> None:
    R = np.full((2, 2), 3.0)
    assert distance_tolerance(DEFAULT, R) == DEFAULT.verify(1.0) * (1.0 + 6.0)
