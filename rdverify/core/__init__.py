"""The numerical core: the MDP and everything the paper defines on it, computed exactly.

Owns the validated :class:`~rdverify.core.mdp.MDP` (and its sparse twin), policies,
occupancy measures ψ^π / μ^π and scores ρ^π, the neighbours π†{s;a} and the matrix Φ, the
influence quantities of the theorems (Γ, ζ, β^μ, μ_min, Δ), the errors and tolerances every
layer shares, and the JSON file I/O.  It is the bottom layer: it imports nothing from the rest
of rdverify, only numpy and scipy.
"""
