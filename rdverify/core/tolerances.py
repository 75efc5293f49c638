"""The one place where numerical tolerances live (docs/design.md, "Numerical policy").

Two different kinds, never mixed up:

* the defense's *tight-set tolerance* is a parameter of the algorithm
  (``TIGHT_SET_TOLERANCE``, 1e-4 as in the paper's experiments, Section 6);
* *solver accuracy* (what we ask of the QP/LP backends) and the *verification
  tolerances* derived from it: how far a KKT residual, a constraint or an
  inequality of a claim may miss before it counts as violated.

``Accuracy`` bundles a solver accuracy ``eps`` with the derived checks.  The
default ``eps = 1e-9`` is reached reliably by piqp, Clarabel and HiGHS on every
instance we generate; asking for much less (1e-12) makes interior-point solvers
stall on easy instances.  ``TIGHT`` (1e-11, used by ``replay`` to triage a
failure as numerical) is still reachable by piqp and HiGHS on small problems.

Verification tolerances are relative to the problem's scale
(``scale = 1 + max |R|``):

* ``verify = 1e3 * eps * scale`` for KKT residuals and feasibility of solver
  output (interior-point solvers meet ``eps`` on a scaled problem, so the
  unscaled residual can be a few orders larger);
* ``claim = 1e4 * eps * scale`` for the inequalities of the paper's claims, which
  chain several solver outputs (attack, defense, MDP solves).

Tolerances in the quantities' own units (issue 15): a check of a quantity uses a tolerance
relative to the scale of *that* quantity, not to the reward scale of the instance:

* an alignment Γ_{s,a}(π) = ⟨ψ^{π†{s;a}} − ψ^{π†}, ψ^π⟩ is in units of μ^{π†}(s)² (its size:
  Γ_{s,a}(π†) ≤ β^μ − μ(s)², Theorem 3's proof), so :func:`alignment_tolerance` is
  ``1e3 * eps * μ(s)²`` — an absolute 1e-6 would accept Γ = −1e-6 where μ(s)² = 1e-4;
* a score ρ^π_R = ⟨ψ^π, R⟩ is a convex combination of R's entries, so what it can be wrong
  by is relative to the reward range max R − min R (:func:`score_tolerance`,
  ``1e3 * eps * range`` plus roundoff at max|R|);
* a distance between reward functions is relative to their norm (:func:`distance_tolerance`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

TIGHT_SET_TOLERANCE = 1e-4
"""The paper's tolerance for computing the tight set Θ^ε (Section 6)."""

UNIQUE_OPTIMUM_TOLERANCE = 1e-7
"""π† must beat every neighbour by more than this (relative to scale) to be 'uniquely optimal'."""

LINEAR_ALGEBRA_TOLERANCE = 1e-10
"""Relative accuracy of exact MDP computations (direct solves, policy iteration)."""


@dataclass(frozen=True)
class Accuracy:
    """Solver accuracy and the verification tolerances derived from it."""

    eps: float = 1e-9

    def verify(self, scale: float = 1.0) -> float:
        """Tolerance for the KKT/feasibility checks of one solver result."""
        return 1e3 * self.eps * max(1.0, scale)

    def claim(self, scale: float = 1.0) -> float:
        """Tolerance for the inequality of a claim (chains several solves)."""
        return 1e4 * self.eps * max(1.0, scale)


DEFAULT = Accuracy(1e-9)
TIGHT = Accuracy(1e-11)
LOOSE = Accuracy(1e-5)


def alignment_tolerance(accuracy: Accuracy, mu: np.ndarray) -> np.ndarray:
    """Tolerance of Γ_{s,a} ≥ 0 per neighbour, in units of μ^{π†}(s)² (``mu`` = μ^{π†}(s) of
    each neighbour's state): ``1e3·eps·μ(s)²`` (the verification accuracy, relative)."""
    return accuracy.verify(1.0) * np.asarray(mu, dtype=float) ** 2


def reward_range(R: np.ndarray) -> float:
    """max R − min R: the scale of every score difference under R."""
    return float(np.max(R) - np.min(R))


def score_tolerance(accuracy: Accuracy, R: np.ndarray) -> float:
    """Tolerance of a comparison of scores under R: ``1e3·eps·(max R − min R)`` plus the roundoff
    ``eps·(1 + max|R|)`` of a score itself (a constant R has every score equal up to roundoff)."""
    R = np.asarray(R, dtype=float)
    return accuracy.verify(1.0) * reward_range(R) + accuracy.eps * (1.0 + float(np.max(np.abs(R))))


def distance_tolerance(accuracy: Accuracy, R: np.ndarray) -> float:
    """Tolerance of a distance ‖R − R'‖₂ between reward functions: ``1e3·eps·(1 + ‖R‖₂)``."""
    return accuracy.verify(1.0) * (1.0 + float(np.linalg.norm(np.asarray(R, dtype=float))))


def certificate_tolerance(accuracy: Accuracy, R_hat: np.ndarray, coef: np.ndarray, mu: np.ndarray,
                          residual: float = 0.0) -> float:
    """Tolerance of ρ_R(π) ≥ ρ̂(π) for a plausible R = R̂ + Σ_k c_k φ_k + r (Lemma 1, c ≥ 0).

    ρ_R(π) − ρ̂(π) = Σ_k c_k Γ_k(π) + ⟨ψ^π, r⟩, so the tolerance is in the units of what it is made
    of: Σ_k c_k · alignment_tolerance_k (μ(s)² units) + score_tolerance(R̂) + max|r|, not the
    claim tolerance at max|R|, which grows with c (to ~1e-3 for the cone with large α)."""
    c = np.maximum(np.asarray(coef, dtype=float), 0.0)
    return float(c @ alignment_tolerance(accuracy, mu)) + score_tolerance(accuracy, R_hat) + abs(residual)
