"""``rdverify defend``: the optimal defense policy πD for a poisoned MDP (P3, Theorems 1 and 5)."""

from __future__ import annotations

import argparse

from rdverify.cli.output import parse_float, policy_table, print_json
from rdverify.core.mdpfile import read_mdp
from rdverify.core.occupancy import score
from rdverify.core.tolerances import TIGHT_SET_TOLERANCE
from rdverify.pipelines.defense import defend
from rdverify.solvers.registry import names


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add the ``defend`` subcommand to ``sub``."""
    p = sub.add_parser("defend", help="compute the defense policy for a poisoned MDP (P3)")
    p.add_argument("file", help="poisoned MDP file (rdverify.mdp/1)")
    mode = p.add_mutually_exclusive_group()
    mode.add_argument("--epsilon-defense", help="εD, an upper bound on ε† (default inf)")
    mode.add_argument("--epsilon-known", help="the known attack parameter ε†")
    p.add_argument("--tolerance", default=str(TIGHT_SET_TOLERANCE), help="tight-set tolerance")
    p.add_argument("--backend", default="scipy", choices=names("lp"))
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Defend a poisoned MDP file (problem P3, Theorems 1 and 5); print πD or JSON."""
    poisoned = read_mdp(args.file)
    tol = parse_float(args.tolerance, "tolerance")
    if args.epsilon_known is not None:
        d = defend(poisoned, epsilon_known=parse_float(args.epsilon_known, "epsilon-known"),
                   tolerance=tol, backend=args.backend)
    else:
        eps_d = parse_float(args.epsilon_defense, "epsilon-defense") if args.epsilon_defense else float("inf")
        d = defend(poisoned, epsilon_defense=eps_d, tolerance=tol, backend=args.backend)
    rho_target = score(poisoned, d.target)
    if args.json:
        print_json(
            {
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
                "backend": d.backend,
                "status": d.status,
                "residuals": d.residuals,
                "solve_time": d.solve_time,
            }
        )
        return 0
    print(f"defense ({d.mode} parameter) on {poisoned.name or args.file}: backend {d.backend} ({d.status})")
    print(f"recovered π† = {list(map(int, d.target))}; ε̂ = {d.epsilon_hat:.6g}; ε used = {d.epsilon:.6g}")
    print(f"tight set Θ (tolerance {d.tolerance:g}): {[list(p) for p in d.tight_set]}")
    print("defense policy πD:")
    print(policy_table(d.policy, d.target))
    print(f"ρ̂^πD = {d.objective:.4f} (a certified lower bound on ρ̄^πD); ρ̂^π† = {rho_target:.4f}")
    return 0
