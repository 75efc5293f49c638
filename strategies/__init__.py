"""Hypothesis strategies for rdverify: MDP families, targets, rewards and parameters.

Built from small integers and normalised integer weights, so failing cases
shrink toward few states, few actions and round numbers.
"""

from rdverify.strategies.cases import cases
from rdverify.strategies.mdps import FAMILIES, mdps
from rdverify.strategies.params import epsilons, gammas, initial_distributions, tolerances

__all__ = ["FAMILIES", "cases", "epsilons", "gammas", "initial_distributions", "mdps", "tolerances"]
