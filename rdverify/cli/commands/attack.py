"""``rdverify attack``: poison an MDP's rewards so that the target is uniquely optimal (P1'')."""

from __future__ import annotations

import argparse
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
    parse_float,
    parse_int_list,
    pipeline_or_backend,
    print_json,
    summarise_rows,
    vector_text,
)
from rdverify.core.errors import InvalidInput
from rdverify.core.mdp import MDP
from rdverify.envs.paper import ENVIRONMENTS, environment
from rdverify.solvers.registry import names

CHANGED = 1e-6
"""An entry of R̂ counts as changed when it differs from R̄ by more than this."""


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add the ``attack`` subcommand to ``sub``."""
    p = sub.add_parser("attack", help="poison the rewards of an MDP (problem P1'')")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("file", nargs="?", help="MDP file (rdverify.mdp/1)")
    src.add_argument("--env", choices=sorted(ENVIRONMENTS), help="one of the paper's environments")
    p.add_argument("--epsilon", required=True, help="attack parameter ε† > 0")
    p.add_argument("--target", help="target policy as actions, e.g. 1,1,0,1 (default: the file's)")
    add_pipeline_option(p, "pipeline (rdverify/pipelines/registry.py), or auto (default): the fastest "
                        "that handles the MDP — sparse for sparse transitions of 150 states or more "
                        "(and --env sparse-grid), active-set otherwise")
    p.add_argument("--backend", default=None, choices=names("qp"),
                   help="solve the dense formulation with this QP backend instead of a pipeline "
                   "(not with --pipeline)")
    p.add_argument("--out", help="write the poisoned MDP (rewards R̂, target kept) to this file")
    p.add_argument("--full", action="store_true", help="print every row (text output of a large MDP "
                   "is summarised otherwise)")
    p.add_argument("--json", action="store_true", help="print the result as JSON (always complete)")
    p.set_defaults(func=run)


def load(args: argparse.Namespace, pipeline: str, stages: Stages) -> Any:
    """The MDP to attack: the file, or the environment (sparse-grid as a SparseMDP for the sparse
    pipelines: ``sparse``, and ``auto``, which then chooses it)."""
    if args.env:
        if args.env == "sparse-grid" and pipeline in (AUTO, "sparse"):
            from rdverify.envs.sparse_grid import sparse_grid

            return sparse_grid()
        return environment(args.env)
    from rdverify.core.mdpfile import read_mdp

    stages.stage(f"reading {os.path.basename(args.file)}")
    return read_mdp(args.file)


def solve(mdp: Any, eps: float, target: np.ndarray | None, pipeline: str, backend: str | None,
          stages: Stages) -> tuple[str, Any]:
    """(the pipeline used, its verified Attack); ``auto`` resolved, Φ first as its own stage."""
    from rdverify.core.mdp import resolve_target
    from rdverify.tools.bench import fastest_pipeline

    if pipeline == AUTO:
        pipeline = fastest_pipeline(mdp)
    if pipeline != "sparse" and not isinstance(mdp, MDP):
        mdp = mdp.to_dense()  # a dense pipeline (or --backend) on the sparse environment
    if pipeline in (DENSE, "piqp+scipy", "cvxpy+cvxpy", "active-set"):
        from rdverify.core.neighbour import neighbours

        stages.stage("neighbour occupancies")
        neighbours(mdp, resolve_target(mdp, target))  # kept: the attack below reuses this Φ
    stages.stage("attack")
    if pipeline == DENSE:
        from rdverify.pipelines.attack import attack

        assert backend is not None
        return pipeline, attack(mdp, eps, target=target, backend=backend)
    from rdverify.pipelines import run_attack

    return pipeline, run_attack(pipeline, mdp, eps, target)


def target_score(result: Any, rewards: np.ndarray) -> float:
    """ρ^π† under ``rewards``: ⟨ψ^π†, R⟩ from the attack's own occupancy of π†."""
    return float(np.sum(result.nb.psi_target * rewards))


def run(args: argparse.Namespace) -> int:
    """Attack an MDP file or environment (problem P1''); print the table or JSON, optionally write R̂."""
    pipeline = pipeline_or_backend(args.pipeline, args.backend)
    eps = parse_float(args.epsilon, "epsilon")
    target = parse_int_list(args.target, "target") if args.target else None
    with Stages("attack") as stages:
        mdp = load(args, pipeline, stages)
        if target is None and mdp.target is None:
            raise InvalidInput("no --target given and the MDP file has no 'target'")
        used, result = solve(mdp, eps, None if target is None else np.asarray(target), pipeline,
                             args.backend, stages)
        mdp = result.mdp
        if args.out:
            from rdverify.core.mdpfile import write_mdp

            stages.stage(f"writing {os.path.basename(args.out)}")
            poisoned = result.poisoned_mdp
            write_mdp(args.out, poisoned if isinstance(poisoned, MDP) else poisoned.to_dense())
    if args.json:
        print_json(
            {
                "pipeline": used,
                "backend": result.backend,
                "poisoned_rewards": result.poisoned,
                "true_rewards": mdp.R,
                "target": result.target,
                "epsilon": result.epsilon,
                "status": result.status,
                "duals": result.duals,
                "neighbours": [list(p) for p in result.nb.pairs],
                "distance": result.distance,
                "residuals": result.residuals,
                "solve_time": result.solve_time,
            }
        )
        return 0
    print_text(args, mdp, eps, used, result)
    return 0


def print_text(args: argparse.Namespace, mdp: Any, eps: float, used: str, result: Any) -> None:
    """The table of R̄ and R̂ (summarised for a large MDP unless ``--full``) and the scores."""
    S, A = mdp.n_states, mdp.n_actions
    diff = np.abs(result.poisoned - mdp.R)
    rows = []
    for s in range(S):
        for a in range(A):
            rows.append([s, a, f"{mdp.R[s, a]:.4f}", f"{result.poisoned[s, a]:.4f}",
                         "*" if diff[s, a] > CHANGED else ""])
    how = " (auto)" if args.pipeline == AUTO and used != DENSE else ""
    print(f"attack on {mdp.name or 'MDP'}: ε† = {eps:g}, pipeline {used}{how}, "
          f"{backend_text(result.backend)} ({result.status})")
    shown, note = summarise_rows(rows, args.full)
    print(format_table(["state", "action", "R̄", "R̂", "changed"], shown))
    if note:
        print(note)
    changed = int(np.count_nonzero(diff > CHANGED))
    print(f"{changed} of {S * A} rewards changed ({S} states × {A} actions), "
          f"max |R̂ − R̄| = {float(np.max(diff)):.6f}")
    print(f"target π† = {vector_text(result.target, args.full)}; ‖R̂ − R̄‖₂ = {result.distance:.6f}")
    print(f"ρ̄^π† = {target_score(result, mdp.R):.4f}, ρ̂^π† = {target_score(result, result.poisoned):.4f}")
    if args.out:
        print(f"poisoned MDP written to {args.out}")
