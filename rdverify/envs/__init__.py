"""The environments: the paper's MDPs (chain, navigation, gridworld, bandit) and sparse-grid.

Owns the exact definitions of the MDPs of the paper's experiments and the large sparse grid
used by the benchmark.  May import only :mod:`rdverify.core`.
"""
