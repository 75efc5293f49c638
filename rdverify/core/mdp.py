"""The MDP type M = (S, A, R, P, γ, σ) of Section 2 (Preliminaries), validated on construction."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from rdverify.core.errors import InvalidInput

PROBABILITY_TOLERANCE = 1e-9
"""Transition rows and σ must sum to 1 within this."""


def _frozen(x: np.ndarray) -> np.ndarray:
    arr = np.array(x, dtype=float, copy=True)
    arr.setflags(write=False)
    return arr


def _as_float_array(value: object, what: str) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InvalidInput(f"{what} must be an array of numbers") from exc
    return arr


def check_distribution(p: np.ndarray, what: str) -> None:
    """Probabilities are finite, non-negative and sum to 1 along the last axis.

    The first test passes exactly when all of them hold (a NaN fails both comparisons, −∞ the
    first, +∞ the second); only then does the check end there, otherwise the checks below name
    the problem."""
    if p.size and p.min() >= 0.0 and float(np.abs(p.sum(axis=-1) - 1.0).max()) <= PROBABILITY_TOLERANCE:
        return
    if not np.all(np.isfinite(p)):
        raise InvalidInput(f"{what} contains NaN or infinite probabilities")
    if np.any(p < 0):
        idx = tuple(int(i) for i in np.argwhere(p < 0)[0])
        raise InvalidInput(f"{what} has a negative probability at index {list(idx)}")
    sums = p.sum(axis=-1)
    bad = np.abs(sums - 1.0) > PROBABILITY_TOLERANCE
    if np.any(bad):
        idx = tuple(int(i) for i in np.argwhere(np.atleast_1d(bad))[0])
        total = float(np.atleast_1d(sums)[idx])
        where = f" at {list(idx)}" if p.ndim > 1 else ""
        raise InvalidInput(f"{what}{where} sums to {total:.12g}, not 1")


N_STATES = property(lambda self: self.R.shape[0], doc="|S| (the reward table's first axis)")
N_ACTIONS = property(lambda self: self.R.shape[1], doc="|A| (the reward table's second axis)")
"""``n_states`` and ``n_actions`` of the dense and the sparse MDP (read often: from R's shape,
without a function call of their own)."""


def reward_scale(R: np.ndarray) -> float:
    """1 + max|R|: the scale verification tolerances are relative to (the array method, without
    numpy's Python-level reduction wrapper; the same number; NaN gives NaN)."""
    return 1.0 + float(np.abs(R).max())


def check_target(target: object, n_states: int, n_actions: int) -> np.ndarray:
    """A deterministic policy as a length-S vector of actions in range."""
    try:
        arr = np.asarray(target)
    except (TypeError, ValueError) as exc:
        raise InvalidInput("target must be a list of integer actions") from exc
    if arr.ndim != 1 or arr.shape[0] != n_states:
        raise InvalidInput(
            f"target has length {arr.shape[0] if arr.ndim == 1 else arr.shape}, "
            f"expected one action per state ({n_states})"
        )
    if arr.dtype.kind == "f":
        if not np.all(np.isfinite(arr)) or np.any(arr != np.round(arr)):
            raise InvalidInput("target must contain integer actions")
    elif arr.dtype.kind not in "iu":
        raise InvalidInput("target must contain integer actions")
    arr = arr.astype(np.int64)
    bad = (arr < 0) | (arr >= n_actions)
    if np.any(bad):
        s = int(np.argmax(bad))
        raise InvalidInput(
            f"target action {int(arr[s])} at state {s} is out of range 0..{n_actions - 1}"
        )
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class MDP:
    """An immutable finite MDP.

    ``P[s, a, s']`` transition probabilities (S, A, S); ``R[s, a]`` rewards;
    ``sigma`` initial distribution; ``gamma`` ∈ [0, 1).  ``target`` (optional)
    is a deterministic policy carried along (the attacker's π†), ``name`` a label.
    """

    P: np.ndarray
    R: np.ndarray
    sigma: np.ndarray
    gamma: float
    target: np.ndarray | None = None
    name: str = ""

    def __post_init__(self) -> None:
        P = _as_float_array(self.P, "transitions")
        R = _as_float_array(self.R, "rewards")
        sigma = _as_float_array(self.sigma, "initial distribution")
        if P.ndim != 3 or P.shape[0] != P.shape[2]:
            raise InvalidInput(f"transitions must have shape (S, A, S), got {P.shape}")
        S, A = P.shape[0], P.shape[1]
        if S < 1:
            raise InvalidInput("an MDP needs at least one state")
        if A < 2:
            raise InvalidInput(f"an MDP needs at least 2 actions, got {A}")
        if R.shape != (S, A):
            raise InvalidInput(f"rewards must have shape ({S}, {A}), got {R.shape}")
        if sigma.shape != (S,):
            raise InvalidInput(f"initial distribution must have length {S}, got shape {sigma.shape}")
        check_distribution(P, "transitions")
        check_distribution(sigma, "initial distribution")
        if not np.all(np.isfinite(R)):
            raise InvalidInput("rewards contain NaN or infinite values")
        try:
            gamma = float(self.gamma)
        except (TypeError, ValueError) as exc:
            raise InvalidInput("gamma must be a number") from exc
        if not (np.isfinite(gamma) and 0.0 <= gamma < 1.0):
            raise InvalidInput(f"gamma must be in [0, 1), got {self.gamma}")
        object.__setattr__(self, "P", _frozen(P))
        object.__setattr__(self, "R", _frozen(R))
        object.__setattr__(self, "sigma", _frozen(sigma))
        object.__setattr__(self, "gamma", gamma)
        if self.target is not None:
            object.__setattr__(self, "target", check_target(self.target, S, A))

    n_states = N_STATES
    n_actions = N_ACTIONS

    @property
    def scale(self) -> float:
        """The reward scale 1 + max|R| that verification tolerances are relative to (kept with the
        very R array it was computed from: R is read-only)."""
        kept = self.__dict__.get("_scale")
        if kept is not None and kept[0] is self.R:
            return kept[1]
        value = reward_scale(self.R)
        object.__setattr__(self, "_scale", (self.R, value))
        return value

    def with_rewards(self, R: np.ndarray) -> MDP:
        """The same MDP with rewards replaced (e.g. the poisoned M̂): P, σ and the target are
        this MDP's, validated and read-only, so they are shared rather than copied and checked
        again; R is checked exactly as the constructor checks it."""
        R = _as_float_array(R, "rewards")
        if R.shape != (self.n_states, self.n_actions):
            raise InvalidInput(f"rewards must have shape ({self.n_states}, {self.n_actions}), got {R.shape}")
        if not np.logical_and.reduce(np.isfinite(R), axis=None):
            raise InvalidInput("rewards contain NaN or infinite values")
        return self._sharing(_frozen(R), self.target)

    def with_target(self, target: object) -> MDP:
        """The same MDP carrying another target policy π† (validated; None drops it); P, R and σ
        are shared, as in :meth:`with_rewards`."""
        checked = None if target is None else check_target(target, self.n_states, self.n_actions)
        return self._sharing(self.R, checked)

    def _sharing(self, R: np.ndarray, target: np.ndarray | None) -> MDP:
        """A new MDP with this one's validated, read-only P, σ, γ and name, and the given R and
        target (already validated and read-only)."""
        new = object.__new__(MDP)
        for name, value in (("P", self.P), ("R", R), ("sigma", self.sigma), ("gamma", self.gamma),
                            ("target", target), ("name", self.name)):
            object.__setattr__(new, name, value)
        return new

    def __hash__(self) -> int:  # identity hash: arrays are not hashable
        return id(self)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, MDP):
            return NotImplemented
        return (
            self.gamma == other.gamma
            and np.array_equal(self.P, other.P)
            and np.array_equal(self.R, other.R)
            and np.array_equal(self.sigma, other.sigma)
            and (
                (self.target is None and other.target is None)
                or (
                    self.target is not None
                    and other.target is not None
                    and np.array_equal(self.target, other.target)
                )
            )
        )


class Targeted(Protocol):
    """Anything with a size and an optional target (the dense MDP and the sparse one)."""

    @property
    def target(self) -> np.ndarray | None:
        """The carried target policy π† (an action per state), if any."""
        ...

    @property
    def n_states(self) -> int:
        """|S|."""
        ...

    @property
    def n_actions(self) -> int:
        """|A|."""
        ...


def resolve_target(mdp: Targeted, target: object = None) -> np.ndarray:
    """The target policy π†: ``target`` if given (validated), else the one the MDP carries."""
    if target is None:
        if mdp.target is None:
            raise InvalidInput("no target policy given and the MDP carries none")
        return np.array(mdp.target, dtype=np.int64)
    return np.array(check_target(target, mdp.n_states, mdp.n_actions), dtype=np.int64)
