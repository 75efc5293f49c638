"""``rdverify attack``: poison an MDP's rewards so that the target is uniquely optimal (P1'')."""

from __future__ import annotations

import argparse

import numpy as np

from rdverify.cli.output import (
    format_table,
    parse_float,
    parse_int_list,
    print_json,
)
from rdverify.core.errors import InvalidInput
from rdverify.core.mdpfile import read_mdp, write_mdp
from rdverify.core.occupancy import score
from rdverify.envs.paper import ENVIRONMENTS, environment
from rdverify.pipelines.attack import attack
from rdverify.solvers.registry import names


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add the ``attack`` subcommand to ``sub``."""
    p = sub.add_parser("attack", help="poison the rewards of an MDP (problem P1'')")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("file", nargs="?", help="MDP file (rdverify.mdp/1)")
    src.add_argument("--env", choices=sorted(ENVIRONMENTS), help="one of the paper's environments")
    p.add_argument("--epsilon", required=True, help="attack parameter ε† > 0")
    p.add_argument("--target", help="target policy as actions, e.g. 1,1,0,1 (default: the file's)")
    p.add_argument("--backend", default="piqp", choices=names("qp"))
    p.add_argument("--out", help="write the poisoned MDP (rewards R̂, target kept) to this file")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Attack an MDP file or environment (problem P1''); print the table or JSON, optionally write R̂."""
    mdp = environment(args.env) if args.env else read_mdp(args.file)
    eps = parse_float(args.epsilon, "epsilon")
    target = parse_int_list(args.target, "target") if args.target else None
    if target is None and mdp.target is None:
        raise InvalidInput("no --target given and the MDP file has no 'target'")
    result = attack(mdp, eps, target=None if target is None else np.asarray(target), backend=args.backend)
    if args.out:
        write_mdp(args.out, result.poisoned_mdp)
    if args.json:
        print_json(
            {
                "poisoned_rewards": result.poisoned,
                "true_rewards": mdp.R,
                "target": result.target,
                "epsilon": result.epsilon,
                "backend": result.backend,
                "status": result.status,
                "duals": result.duals,
                "neighbours": [list(p) for p in result.nb.pairs],
                "distance": result.distance,
                "residuals": result.residuals,
                "solve_time": result.solve_time,
            }
        )
        return 0
    S, A = mdp.n_states, mdp.n_actions
    rows = []
    for s in range(S):
        for a in range(A):
            changed = abs(result.poisoned[s, a] - mdp.R[s, a]) > 1e-6
            rows.append([s, a, f"{mdp.R[s, a]:.4f}", f"{result.poisoned[s, a]:.4f}",
                         "*" if changed else ""])
    print(f"attack on {mdp.name or 'MDP'}: ε† = {eps:g}, backend {result.backend} ({result.status})")
    print(format_table(["state", "action", "R̄", "R̂", "changed"], rows))
    poisoned = result.poisoned_mdp
    print(f"target π† = {list(map(int, result.target))}; ‖R̂ − R̄‖₂ = {result.distance:.6f}")
    print(f"ρ̄^π† = {score(mdp, result.target):.4f}, ρ̂^π† = {score(poisoned, result.target):.4f}")
    if args.out:
        print(f"poisoned MDP written to {args.out}")
    return 0
