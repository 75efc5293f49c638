"""Pipelines: the attack (P1''), the defense (P3) and the named ways of solving them.

Owns :class:`~rdverify.pipelines.attack.Attack` and :class:`~rdverify.pipelines.defense.Defense`
(each built in one place), the defense's steps (recovering π†, ε̂, the tight set Θ^ε), and the
named pipelines (``piqp+scipy``, ``cvxpy+cvxpy``, ``active-set``, ``sparse``, ``reference``) in
:mod:`~rdverify.pipelines.registry`.  May import :mod:`rdverify.solvers` and :mod:`rdverify.core`.
"""

from rdverify.pipelines.registry import (
    CHECKED,
    PIPELINES,
    Pipeline,
    checked_pipelines,
    get_pipeline,
    register_pipeline,
    run_attack,
    run_defense,
)

__all__ = ["CHECKED", "PIPELINES", "Pipeline", "checked_pipelines", "get_pipeline", "register_pipeline",
           "run_attack", "run_defense"]
