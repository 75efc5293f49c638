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
"""

from __future__ import annotations

from dataclasses import dataclass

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
