"""``rdverify bench``: wall time and peak memory per pipeline (Table 1 of the paper and beyond)."""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from rdverify.cli.output import (
    AUTO,
    check_pipeline,
    format_table,
    jsonable,
    parse_float,
    parse_int_list,
    print_json,
)
from rdverify.core.errors import InvalidInput
from rdverify.tools.bench import (
    DEFAULT_PIPELINES,
    DEFAULT_REPEAT,
    DEFAULT_SIZES,
    THROUGHPUT_INSTANCES,
    THROUGHPUT_REPEAT,
    fastest_for_env,
    run_bench,
    throughput,
)


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add the ``bench`` subcommand to ``sub``."""
    p = sub.add_parser("bench", help="benchmark the attack/defense pipelines (medians, memory, ratios)")
    p.add_argument("--env", default="chain",
                   help="chain (default), sparse-grid, navigation, gridworld, bandit")
    p.add_argument("--sizes", default=",".join(map(str, DEFAULT_SIZES)),
                   help="state counts, e.g. 4,10,20,50,100")
    which = p.add_mutually_exclusive_group()
    which.add_argument("--pipelines", default=None,
                       help=f"comma-separated pipeline names (default {','.join(DEFAULT_PIPELINES)})")
    which.add_argument("--pipeline", default=None, metavar="NAME|auto",
                       help="one pipeline, the same as --pipelines NAME; auto: the fastest for the env "
                       "(sparse for sparse-grid, active-set otherwise)")
    p.add_argument("--repeat", type=int, default=None,
                   help=f"timed runs per row after one warm-up (median; default {DEFAULT_REPEAT}; "
                   f"with --throughput {THROUGHPUT_REPEAT}, each re-running every pipeline on the "
                   "same instances)")
    p.add_argument("--time-limit", default="120", help="per-run limit in seconds; slower rows are skipped")
    p.add_argument("--throughput", action="store_true",
                   help="instances/s of the property pipeline on random small MDPs instead")
    p.add_argument("--instances", type=int, default=THROUGHPUT_INSTANCES,
                   help="timed instances per pipeline for --throughput")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.add_argument("--out", help="also write the JSON result to this file")
    p.set_defaults(func=run)


def _progress(msg: str) -> None:
    sys.stderr.write(msg + "\n")
    sys.stderr.flush()


def _fmt(x: float | None, digits: int = 4) -> str:
    return "—" if x is None else f"{x:.{digits}f}"


def chosen_pipelines(args: argparse.Namespace) -> list[str]:
    """``--pipeline NAME|auto`` (one), else ``--pipelines`` (default: every pipeline of the table)."""
    if args.pipeline is not None:
        name = check_pipeline(args.pipeline.strip())
        return [fastest_for_env(args.env) if name == AUTO else name]
    if args.pipelines is None:
        return list(DEFAULT_PIPELINES)
    pipelines = [p for p in args.pipelines.replace(" ", "").split(",") if p]
    if not pipelines:
        raise InvalidInput("--pipelines is empty")
    return pipelines


def run(args: argparse.Namespace) -> int:
    """Run the benchmark (or ``--throughput``); print the table or JSON, optionally write it."""
    pipelines = chosen_pipelines(args)
    if args.throughput:
        if args.instances < 1:
            raise InvalidInput("--instances must be at least 1")
        repeat = THROUGHPUT_REPEAT if args.repeat is None else args.repeat  # throughput() checks it
        result: dict[str, Any] = {"throughput": throughput(pipelines, args.instances, progress=_progress,
                                                           repeat=repeat)}
        text = format_table(
            ["pipeline", "instances/s (median)", "runs", "ratio to cvxpy", "errors",
             "solved alone (attack / defense)"],
            [[r["pipeline"], f"{r['per_second']:.1f}", r["runs"], _fmt(r["ratio_to_cvxpy"], 1), r["errors"],
              f"{r['attacks_alone']} / {r['defenses_alone']} (batched)" if r.get("batched") else "-"]
             for r in result["throughput"]],
        )
    else:
        sizes = parse_int_list(args.sizes, "sizes")
        if not sizes or min(sizes) < 1:
            raise InvalidInput("--sizes must be positive integers")
        limit = parse_float(args.time_limit, "time limit")
        if not limit > 0:
            raise InvalidInput("--time-limit must be positive")
        repeat = DEFAULT_REPEAT if args.repeat is None else args.repeat
        result = run_bench(args.env, sizes, pipelines, repeat, limit, progress=_progress)
        lines = [format_table(
            ["env", "S", "A", "pipeline", "attack s", "defense s", "peak MB", "ratio to cvxpy"],
            [[r["env"], r["n_states"], r["n_actions"], r["pipeline"], _fmt(r["attack_s"]),
              _fmt(r["defense_s"]), f"{r['peak_mb']:.0f}", _fmt(r["ratio_to_cvxpy"], 3)]
             for r in result["rows"]],
        )]
        for s in result["skipped"]:
            lines.append(f"note: S={s['n_states']} {s['pipeline']}: {s['note']}")
        for p, g in result["growth"].items():
            pts = ", ".join(f"S={s}: {t:.3g} s" for s, t in zip(g["sizes"], g["total_s"], strict=True))
            lines.append(f"growth {p}: time ∝ S^{g['exponent']:.2f}  ({pts})")
        text = "\n".join(lines)
    if args.out:
        with open(args.out, "w") as fh:
            json.dump(jsonable(result), fh, indent=1)
    if args.json:
        print_json(result)
    else:
        print(text)
    return 0
