"""Cases: an MDP with true rewards R̄, a target π†, ε†, εD, the defense tolerance and extras."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from hypothesis import strategies as st
from rdverify.strategies.mdps import mdps
from rdverify.strategies.params import defense_epsilon, epsilons, integer_vectors, reused, tolerances

from rdverify.core.occupancy import optimal_policy
from rdverify.core.tolerances import TIGHT_SET_TOLERANCE
from rdverify.suite.case import Case


@reused
@st.composite
def targets(draw, S: int, A: int) -> np.ndarray:
    return draw(integer_vectors(S, 0, A - 1))


@st.composite
def suboptimal_targets(draw, mdp) -> np.ndarray:
    """A target differing from an optimal policy of R̄ in at least one state (the attack has work)."""
    best = optimal_policy(mdp)
    tgt = draw(targets(mdp.n_states, mdp.n_actions))
    s = draw(st.integers(0, mdp.n_states - 1))
    if tgt[s] == best[s]:
        tgt[s] = (best[s] + 1 + draw(st.integers(0, mdp.n_actions - 2))) % mdp.n_actions
    return tgt


@reused
def alphas(k: int) -> st.SearchStrategy[list[float]]:
    """Non-negative cone coefficients (Lemma 1/11) on a grid of quarters."""
    return integer_vectors(k, 0, 8).map(lambda x: (x / 4.0).tolist())


@st.composite
def cases(
    draw,
    family: str | None = None,
    target: str = "suboptimal",
    defense: str = "any",
    vary_tolerance: bool = False,
    extra: Callable | None = None,
) -> Case:
    """A Case.  ``target``: "any" or "suboptimal"; ``defense``: εD "any", "over" (≥ ε†), "under"
    or "just-below" (ε† − εD < 1e-4, the paper's tight-set tolerance).

    ``extra(draw, mdp, target) -> dict`` adds claim-specific primitives.
    """
    mdp = draw(mdps(family))
    tgt = draw(suboptimal_targets(mdp)) if target == "suboptimal" else draw(
        targets(mdp.n_states, mdp.n_actions))
    mdp = mdp.with_target(tgt)
    eps = draw(epsilons())
    eps_d = defense_epsilon(draw, eps, defense)
    tol = draw(tolerances()) if vary_tolerance else TIGHT_SET_TOLERANCE
    more = extra(draw, mdp, tgt) if extra is not None else {}
    return Case(mdp, eps, eps_d, tol, more, mdp.name)
