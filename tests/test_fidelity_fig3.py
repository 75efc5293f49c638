"""Figure 3's statements (Section 6, fig.robustness), asserted on enough seeded runs to mean something.

The paper: "the PostAttack perturbations have a greater negative impact on our defense strategy's
score"; "results for πD+ indicate that this is due to random perturbations prohibiting our
algorithm from identifying all of the elements in Θ" (the larger tolerance recovers them); "a
higher tolerance ... can also lead to a lower performance when there is no noise".  Checked at
σ = 1e-2 (noise a tenth of ε† = 0.1) over ``RUNS`` runs, a difference counting only when it exceeds
``SIGNIFICANCE`` combined standard errors; σ = 0 is deterministic.
"""

from __future__ import annotations

import math

import pytest

from rdverify.tools.reproduce import fig3

RUNS = 40
SIGMA = 1e-2
SIGNIFICANCE = 2.0


@pytest.fixture(scope="module")
def points() -> dict[tuple[str, str, float], fig3.Point]:
    r = fig3.compute(runs=RUNS, seed=0, sigmas=(0.0, SIGMA), show_progress=False)
    return {(p.env, p.mode, p.sigma): p for p in r.points}


def below(a: fig3.Point, ka: str, b: fig3.Point, kb: str) -> bool:
    """mean_a[ka] < mean_b[kb] by more than SIGNIFICANCE combined standard errors."""
    se = math.hypot(a.stderr[ka], b.stderr[kb])
    return a.mean[ka] < b.mean[kb] - SIGNIFICANCE * se


@pytest.mark.parametrize("env", list(fig3.ENVIRONMENTS))
def test_post_attack_noise_hurts_the_defense_more(points, env: str) -> None:
    pre, post = points[(env, "PreAttack", SIGMA)], points[(env, "PostAttack", SIGMA)]
    assert post.n == RUNS and post.solver_failures == 0
    assert below(post, "pi_D", pre, "pi_D"), (pre.mean, post.mean, post.stderr)


@pytest.mark.parametrize("env", list(fig3.ENVIRONMENTS))
def test_post_attack_noise_hides_tight_pairs(points, env: str) -> None:
    """The paper's explanation: PostAttack noise keeps the defense from finding Θ's elements."""
    pre, post = points[(env, "PreAttack", SIGMA)], points[(env, "PostAttack", SIGMA)]
    assert post.tight_size["pi_D"] < pre.tight_size["pi_D"], (pre.tight_size, post.tight_size)
    assert post.tight_size["pi_D_plus"] >= pre.tight_size["pi_D"], (pre.tight_size, post.tight_size)


@pytest.mark.parametrize("env", list(fig3.ENVIRONMENTS))
def test_larger_tolerance_recovers_the_tight_set_under_post_attack_noise(points, env: str) -> None:
    post = points[(env, "PostAttack", SIGMA)]
    assert below(post, "pi_D", post, "pi_D_plus"), (post.mean, post.stderr)


def test_larger_tolerance_costs_without_noise(points) -> None:
    """σ = 0: πD+ (tolerance 1e-1) is never better than πD, and strictly worse on the grid world."""
    for env in fig3.ENVIRONMENTS:
        clean = points[(env, "PreAttack", 0.0)]
        assert clean.mean["pi_D_plus"] <= clean.mean["pi_D"] + 1e-9, env
    grid = points[("gridworld", "PreAttack", 0.0)]
    assert grid.mean["pi_D_plus"] < grid.mean["pi_D"] - 1e-3
