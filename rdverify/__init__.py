"""rdverify: executable claims of "Defense Against Reward Poisoning Attacks in RL".

The data flow (DESIGN.md): Case -> attack -> Attack -> defend -> Defense -> bounds -> property.
"""

from rdverify.attack import Attack, attack
from rdverify.defense import Defense, defend
from rdverify.errors import InvalidInput, RdverifyError, SolverError
from rdverify.mdp import MDP

__version__ = "0.1.0"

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
