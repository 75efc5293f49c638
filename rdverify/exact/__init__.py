"""Exact certificates (issue 11): every counterexample proved, or dismissed, in rational arithmetic.

A failure report's instance is turned into an exact instance (each float's exact binary value;
rows of P renormalised exactly where needed, and recorded), the attack and the defense are solved
exactly from the float answers' hints (the attack's active set, the defense LP's basis), the
quantities the claims talk about are computed exactly, and the property's own statement is
evaluated on them.  :mod:`rdverify.exact.check` re-verifies a certificate from its own data
alone.  Layer: beside ``rdverify.pipelines`` / ``rdverify.envs``, importing ``rdverify.core``
only (and python-flint, fractions, json).
"""
