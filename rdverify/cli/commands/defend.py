"""``rdverify defend``: the optimal defense policy πD for a poisoned MDP (P3, Theorems 1 and 5)."""

from __future__ import annotations

import argparse
import math
import os
from typing import Any

import numpy as np

from rdverify.cli.output import (
    AUTO,
    DENSE,
    Stages,
    add_pipeline_option,
    backend_text,
    format_table,
    pairs_text,
    parse_float,
    pipeline_or_backend,
    print_json,
    summarise_rows,
    vector_text,
)
from rdverify.core.tolerances import TIGHT_SET_TOLERANCE
from rdverify.solvers.registry import names

DETERMINISTIC = 1e-9
"""πD counts as playing π† in a state when π†'s probability there is within this of 1."""


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add the ``defend`` subcommand to ``sub``."""
    p = sub.add_parser("defend", help="compute the defense policy for a poisoned MDP (P3)")
    p.add_argument("file", help="poisoned MDP file (rdverify.mdp/1)")
    mode = p.add_mutually_exclusive_group()
    mode.add_argument("--epsilon-defense", help="εD, an upper bound on ε† (default inf)")
    mode.add_argument("--epsilon-known", help="the known attack parameter ε†")
    p.add_argument("--tolerance", default=str(TIGHT_SET_TOLERANCE), help="tight-set tolerance")
    add_pipeline_option(p, "pipeline (rdverify/pipelines/registry.py), or auto (default): the fastest "
                        "that handles the MDP — sparse for sparse transitions of 150 states or more, "
                        "active-set otherwise")
    p.add_argument("--backend", default=None, choices=names("lp"),
                   help="solve the dense formulation with this LP backend instead of a pipeline "
                   "(not with --pipeline)")
    p.add_argument("--full", action="store_true", help="print every row and pair (text output of a "
                   "large MDP is summarised otherwise)")
    p.add_argument("--json", action="store_true", help="print the result as JSON (always complete)")
    p.set_defaults(func=run)


def recover(pipeline: str, poisoned: Any) -> Any:
    """π†, its neighbours and ε̂ from R̂ the way the pipeline would (None: leave it to the pipeline)."""
    if pipeline == "sparse":
        from rdverify.pipelines.sparse import sparse_recover_target

        return sparse_recover_target(poisoned)
    if pipeline in (DENSE, "piqp+scipy", "cvxpy+cvxpy", "active-set"):
        from rdverify.pipelines.defense import recover_target

        return recover_target(poisoned)
    return None


def solve(poisoned: Any, pipeline: str, backend: str | None, eps_d: float | None, eps_known: float | None,
          tol: float, stages: Stages) -> tuple[str, Any]:
    """(the pipeline used, its verified Defense); ``auto`` resolved, π†'s recovery its own stage."""
    from rdverify.tools.bench import fastest_pipeline

    if pipeline == AUTO:
        pipeline = fastest_pipeline(poisoned)
    stages.stage("neighbour occupancies")
    recovered = recover(pipeline, poisoned)
    stages.stage("defense")
    if pipeline == DENSE:
        from rdverify.pipelines.defense import defend

        assert backend is not None
        return pipeline, defend(poisoned, epsilon_defense=eps_d, epsilon_known=eps_known, tolerance=tol,
                                backend=backend, recovered=recovered)
    from rdverify.pipelines import run_defense

    return pipeline, run_defense(pipeline, poisoned, epsilon_defense=eps_d, epsilon_known=eps_known,
                                 tolerance=tol, recovered=recovered)


def run(args: argparse.Namespace) -> int:
    """Defend a poisoned MDP file (problem P3, Theorems 1 and 5); print πD or JSON."""
    from rdverify.core.mdpfile import read_mdp
    from rdverify.pipelines.defense import defense_mode

    pipeline = pipeline_or_backend(args.pipeline, args.backend)
    tol = parse_float(args.tolerance, "tolerance")
    if args.epsilon_known is not None:
        eps_d, eps_known = None, parse_float(args.epsilon_known, "epsilon-known")
    else:
        eps_d = parse_float(args.epsilon_defense, "epsilon-defense") if args.epsilon_defense else math.inf
        eps_known = None
    with Stages("defend") as stages:
        stages.stage(f"reading {os.path.basename(args.file)}")
        poisoned = read_mdp(args.file)
        defense_mode(eps_d, eps_known, tol)  # bad parameters fail before any solve
        used, d = solve(poisoned, pipeline, args.backend, eps_d, eps_known, tol, stages)
    rho_target = float(np.sum(d.nb.psi_target * poisoned.R))  # ρ̂^π† = ⟨ψ^π†, R̂⟩
    if args.json:
        print_json(
            {
                "pipeline": used,
                "backend": d.backend,
                "policy": d.policy,
                "target": d.target,
                "mode": d.mode,
                "epsilon_hat": d.epsilon_hat,
                "epsilon_used": d.epsilon,
                "epsilon_defense": d.epsilon_defense,
                "tolerance": d.tolerance,
                "tight_set": [list(p) for p in d.tight_set],
                "objective": d.objective,
                "poisoned_score_target": rho_target,
                "status": d.status,
                "residuals": d.residuals,
                "solve_time": d.solve_time,
            }
        )
        return 0
    print_text(args, poisoned, used, d, rho_target)
    return 0


def print_text(args: argparse.Namespace, poisoned: Any, used: str, d: Any, rho_target: float) -> None:
    """π†, ε̂, the tight set and πD (summarised for a large MDP unless ``--full``)."""
    how = " (auto)" if args.pipeline == AUTO and used != DENSE else ""
    print(f"defense ({d.mode} parameter) on {poisoned.name or args.file}: pipeline {used}{how}, "
          f"{backend_text(d.backend)} ({d.status})")
    print(f"recovered π† = {vector_text(d.target, args.full)}; ε̂ = {d.epsilon_hat:.6g}; "
          f"ε used = {d.epsilon:.6g}")
    print(f"tight set Θ (tolerance {d.tolerance:g}): {pairs_text(d.tight_set, args.full)}")
    S, A = d.policy.shape
    target = np.asarray(d.target)
    rows = [[s] + [f"{d.policy[s, a]:.4f}" for a in range(A)] + [int(target[s])] for s in range(S)]
    shown, note = summarise_rows(rows, args.full, "states")
    print("defense policy πD:")
    print(format_table(["state"] + [f"a{a}" for a in range(A)] + ["π†"], shown))
    if note:
        print(note)
    moved = int(np.count_nonzero(d.policy[np.arange(S), target] < 1.0 - DETERMINISTIC))
    print(f"πD departs from π† in {moved} of {S} states")
    print(f"ρ̂^πD = {d.objective:.4f} (a certified lower bound on ρ̄^πD); ρ̂^π† = {rho_target:.4f}")
