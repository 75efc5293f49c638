"""Small Hypothesis strategies for random ergodic instances, private to the library's own tests.

(The property suite gets its full strategies from ``strategies/``; this module is
deliberately small and independent of it.)

Three transition families, all ergodic under *every* policy, so μ^π(s) > 0 for
all π and s and the attack is always feasible:

* ``dense``: every P(s, a, s') ≥ a fixed positive weight;
* ``sparse``: each row is supported on the cycle successor (s + 1) mod S plus a
  random subset of the other states (so every policy's chain contains the cycle);
* ``action_independent``: one dense row per state, shared by all actions.

and one that is not (``reducible``, used separately): rows on random supports and σ a
point mass at state 0, so some policies never reach some states — the target may
even miss one, which makes the attack infeasible (callers filter those out).

For the ergodic kinds, weights are bounded below (0.05 before normalising) and σ has
full support, so instances are well conditioned: μ^π(s) ≥ (1 − γ)·σ(s) stays far from the
'never visited' threshold and R̂ stays of the order of R̄.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from rdverify.core.mdp import MDP

KINDS = ("dense", "sparse", "action_independent")
ALL_KINDS = (*KINDS, "reducible")
GAMMAS = (0.5, 0.9, 0.99)

_weight = st.floats(0.05, 1.0, allow_nan=False, allow_infinity=False)
_reward = st.floats(-5.0, 5.0, allow_nan=False, allow_infinity=False)


@dataclass(frozen=True)
class Instance:
    """A true MDP (rewards R̄, target π†) and the attack parameter ε†."""

    mdp: MDP
    kind: str
    epsilon: float

    @property
    def target(self) -> np.ndarray:
        assert self.mdp.target is not None
        return self.mdp.target


def _normalise(w: np.ndarray) -> np.ndarray:
    return w / w.sum(axis=-1, keepdims=True)


@st.composite
def transitions(draw: st.DrawFn, n_states: int, n_actions: int, kind: str) -> np.ndarray:
    S, A = n_states, n_actions
    if kind == "action_independent":
        w = draw(hnp.arrays(float, (S, S), elements=_weight))
        return np.repeat(_normalise(w)[:, None, :], A, axis=1)
    w = draw(hnp.arrays(float, (S, A, S), elements=_weight))
    if kind == "reducible":
        keep = draw(hnp.arrays(bool, (S, A, S), elements=st.booleans()))
        first = draw(hnp.arrays(np.int64, (S, A), elements=st.integers(0, S - 1)))
        keep[np.arange(S)[:, None], np.arange(A)[None, :], first] = True  # rows never empty
        w = np.where(keep, w, 0.0)
    elif kind == "sparse":
        keep = draw(hnp.arrays(bool, (S, A, S), elements=st.booleans()))
        successor = (np.arange(S) + 1) % S
        keep[np.arange(S), :, successor] = True
        w = np.where(keep, w, 0.0)
    elif kind != "dense":
        raise ValueError(f"unknown kind {kind!r}")
    return _normalise(w)


gammas = st.one_of(st.sampled_from(GAMMAS), st.floats(0.0, 0.99, allow_nan=False))
"""γ from the paper's-style set {0.5, 0.9, 0.99} or drawn from [0, 0.99]."""


@st.composite
def instances(
    draw: st.DrawFn,
    kind: str | None = None,
    max_states: int = 6,
    max_actions: int = 4,
    min_states: int = 1,
) -> Instance:
    """A random ergodic MDP with rewards R̄ ∈ [−5, 5], a random deterministic target and ε† ∈ [0.01, 1]."""
    kind = draw(st.sampled_from(KINDS)) if kind is None else kind
    S = draw(st.integers(max(1, min_states), max_states))
    A = draw(st.integers(2, max_actions))
    P = draw(transitions(S, A, kind))
    R = draw(hnp.arrays(float, (S, A), elements=_reward))
    if kind == "reducible":
        sigma = np.eye(S)[0]
    else:
        sigma = _normalise(draw(hnp.arrays(float, (S,), elements=_weight)))
    gamma = draw(gammas)
    target = draw(hnp.arrays(np.int64, (S,), elements=st.integers(0, A - 1)))
    epsilon = draw(st.floats(0.01, 1.0, allow_nan=False))
    mdp = MDP(P, R, sigma, gamma, target=target, name=f"random-{kind}")
    return Instance(mdp, kind, epsilon)


@st.composite
def policies(draw: st.DrawFn, n_states: int, n_actions: int, deterministic: bool = False) -> np.ndarray:
    """A deterministic action vector or an (S, A) row-stochastic array."""
    if deterministic:
        return draw(hnp.arrays(np.int64, (n_states,), elements=st.integers(0, n_actions - 1)))
    w = draw(hnp.arrays(float, (n_states, n_actions), elements=st.floats(0.0, 1.0)))
    w[:, 0] += 1e-3  # rows never all zero
    return _normalise(w)
