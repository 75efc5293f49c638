"""The Case: one generated instance (docs/design.md, first arrow).

A Case is the true MDP M̄ (rewards R̄, target π†) with the attack parameter ε†,
the defense parameter εD (may be ∞), the defense's tight-set tolerance, and
claim-specific primitives in ``extra`` (coefficients α, δ, C, a policy …).  It
serialises to plain JSON, so a failure report can rebuild every later step.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from rdverify.core.errors import InvalidInput
from rdverify.core.mdp import MDP
from rdverify.core.mdpfile import mdp_from_dict, mdp_to_dict
from rdverify.core.tolerances import TIGHT_SET_TOLERANCE

CASE_FORMAT = "rdverify.case/1"


def _num(x: float) -> float | str:
    return ("inf" if x > 0 else "-inf") if math.isinf(x) else x


def _parse_num(x: object, what: str) -> float:
    if isinstance(x, str) and x in ("inf", "-inf"):
        return math.inf if x == "inf" else -math.inf
    if isinstance(x, bool) or not isinstance(x, int | float):
        raise InvalidInput(f"case: {what} must be a number")
    return float(x)


@dataclass(frozen=True)
class Case:
    """One generated instance: M̄ with its target π†, ε†, εD, the tight-set tolerance, extras."""

    mdp: MDP
    epsilon: float = 0.1
    epsilon_defense: float = math.inf
    tolerance: float = TIGHT_SET_TOLERANCE
    extra: dict[str, Any] = field(default_factory=dict)
    family: str = ""

    def __post_init__(self) -> None:
        if self.mdp.target is None:
            raise InvalidInput("a case needs an MDP with a target policy")

    @property
    def target(self) -> np.ndarray:
        """The attacker's target π† (the MDP's; a Case always has one)."""
        target = self.mdp.target
        assert target is not None  # checked in __post_init__
        return target

    def to_dict(self) -> dict[str, Any]:
        """The ``rdverify.case/1`` JSON object (∞ as the string ``"inf"``)."""
        return {
            "format": CASE_FORMAT,
            "mdp": mdp_to_dict(self.mdp),
            "epsilon": self.epsilon,
            "epsilon_defense": _num(self.epsilon_defense),
            "tolerance": self.tolerance,
            "extra": self.extra,
            "family": self.family,
        }

    def digest(self) -> str:
        """SHA-256 of the canonical JSON: the identity of the instance."""
        text = json.dumps(self.to_dict(), sort_keys=True, default=str)
        return hashlib.sha256(text.encode()).hexdigest()

    def __repr__(self) -> str:
        m = self.mdp
        return (
            f"Case(family={self.family!r}, S={m.n_states}, A={m.n_actions}, gamma={m.gamma}, "
            f"epsilon={self.epsilon}, epsilon_defense={self.epsilon_defense}, "
            f"tolerance={self.tolerance}, extra={self.extra}, target={list(map(int, self.target))}, "
            f"R={m.R.tolist()}, P={m.P.tolist()}, sigma={m.sigma.tolist()})"
        )


def case_from_dict(data: object) -> Case:
    """Validate a parsed ``rdverify.case/1`` object into a Case (InvalidInput on any problem)."""
    if not isinstance(data, dict):
        raise InvalidInput("case: expected a JSON object")
    if data.get("format") != CASE_FORMAT:
        raise InvalidInput(f"case: format is {data.get('format')!r}, expected {CASE_FORMAT!r}")
    for key in ("mdp", "epsilon", "epsilon_defense", "tolerance"):
        if key not in data:
            raise InvalidInput(f"case: missing key '{key}'")
    extra = data.get("extra", {})
    if not isinstance(extra, dict):
        raise InvalidInput("case: 'extra' must be an object")
    return Case(
        mdp=mdp_from_dict(data["mdp"], "case mdp"),
        epsilon=_parse_num(data["epsilon"], "epsilon"),
        epsilon_defense=_parse_num(data["epsilon_defense"], "epsilon_defense"),
        tolerance=_parse_num(data["tolerance"], "tolerance"),
        extra=extra,
        family=str(data.get("family", "")),
    )
