"""Policies: (S, A) row-stochastic arrays; deterministic ones also as length-S vectors.

Neighbours π†{s;a} (Section 2, P1'): follow a ≠ π†(s) at s and π† elsewhere.
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np

from rdverify.core.errors import InvalidInput
from rdverify.core.mdp import PROBABILITY_TOLERANCE, check_distribution


def as_stochastic(policy: np.ndarray, n_states: int, n_actions: int) -> np.ndarray:
    """Return the (S, A) stochastic form of a deterministic vector or a stochastic array."""
    arr = np.asarray(policy)
    if arr.ndim == 1:
        det = np.asarray(arr, dtype=np.int64)
        if det.shape != (n_states,) or np.any(det < 0) or np.any(det >= n_actions):
            raise InvalidInput(f"deterministic policy must be {n_states} actions in 0..{n_actions - 1}")
        out = np.zeros((n_states, n_actions))
        out[np.arange(n_states), det] = 1.0
        return out
    arr = np.asarray(arr, dtype=float)
    if arr.shape != (n_states, n_actions):
        raise InvalidInput(f"policy must have shape ({n_states}, {n_actions}), got {arr.shape}")
    check_distribution(arr, "policy")
    return arr


def is_deterministic(policy: np.ndarray) -> bool:
    """An action vector, or a stochastic array with one action of probability 1 in every row
    (within PROBABILITY_TOLERANCE, absolute: rtol=0, not numpy's default relative 1e-5)."""
    arr = np.asarray(policy)
    if arr.ndim == 1:
        return True
    return bool(np.all(np.isclose(arr.max(axis=1), 1.0, rtol=0.0, atol=PROBABILITY_TOLERANCE)))


def to_deterministic(policy: np.ndarray) -> np.ndarray:
    """The action vector of a deterministic policy given in either form."""
    arr = np.asarray(policy)
    if arr.ndim == 1:
        return arr.astype(np.int64)
    if not is_deterministic(arr):
        raise InvalidInput("policy is not deterministic")
    return np.argmax(arr, axis=1).astype(np.int64)


def neighbour_pairs(target: np.ndarray, n_actions: int) -> list[tuple[int, int]]:
    """The (s, a) with a ≠ π†(s), ordered by s, then a ascending (the rows of Φ; Section 2, P1')."""
    return [(s, a) for s in range(len(target)) for a in range(n_actions) if a != int(target[s])]


def neighbour(target: np.ndarray, s: int, a: int) -> np.ndarray:
    """The neighbour π†{s;a} (Section 2, P1') as an action vector."""
    out = np.array(target, dtype=np.int64, copy=True)
    out[s] = a
    return out


def all_deterministic(n_states: int, n_actions: int) -> Iterator[np.ndarray]:
    """Every deterministic policy (A^S of them); for exhaustive checks on tiny MDPs."""
    import itertools

    for combo in itertools.product(range(n_actions), repeat=n_states):
        yield np.array(combo, dtype=np.int64)
