"""rdverify: executable claims of "Defense Against Reward Poisoning Attacks in RL".

The public API: the validated :class:`MDP`, the attack A(R̄, π†, ε†) (:func:`attack`, problem
P1'') and the defense (:func:`defend`, problem P3), their results and errors.  The layers, from
the bottom (each imports only from the layers below it; ``docs/design.md``):
``core`` → ``solvers`` → ``pipelines`` (beside ``envs``) → ``suite`` → ``campaign`` → ``tools`` → ``cli``.
Importing rdverify has no side effect on the process (no BLAS limit, no Hypothesis profile
loaded) and is cheap: the names below are imported on first use.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from rdverify.core.errors import InvalidInput, RdverifyError, SolverError
    from rdverify.core.mdp import MDP
    from rdverify.pipelines.attack import Attack, attack
    from rdverify.pipelines.defense import Defense, defend

__version__ = "0.1.0"

_EXPORTS = {
    "MDP": "rdverify.core.mdp",
    "InvalidInput": "rdverify.core.errors",
    "RdverifyError": "rdverify.core.errors",
    "SolverError": "rdverify.core.errors",
    "Attack": "rdverify.pipelines.attack",
    "attack": "rdverify.pipelines.attack",
    "Defense": "rdverify.pipelines.defense",
    "defend": "rdverify.pipelines.defense",
}


def __getattr__(name: str) -> Any:
    """Import a public name on first use (PEP 562)."""
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'rdverify' has no attribute {name!r}")
    return getattr(importlib.import_module(module), name)


__all__ = [
    "MDP",
    "Attack",
    "Defense",
    "InvalidInput",
    "RdverifyError",
    "SolverError",
    "attack",
    "defend",
    "__version__",
]
