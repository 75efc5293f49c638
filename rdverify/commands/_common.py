"""Helpers shared by the CLI subcommands: parsing numbers and lists, printing results."""

from __future__ import annotations

import json
import math
import sys
from typing import Any

import numpy as np

from rdverify.errors import InvalidInput


def parse_float(text: str, what: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise InvalidInput(f"{what} must be a number, got '{text}'") from None


def parse_int_list(text: str, what: str) -> list[int]:
    try:
        return [int(x) for x in text.replace(" ", "").split(",") if x != ""]
    except ValueError:
        raise InvalidInput(f"{what} must be a comma-separated list of integers, got '{text}'") from None


def jsonable(value: Any) -> Any:
    """numpy → plain JSON; ±inf and NaN become strings so the output stays valid JSON."""
    if isinstance(value, dict):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return jsonable(value.tolist())
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, float | np.floating):
        f = float(value)
        if math.isnan(f):
            return "nan"
        if math.isinf(f):
            return "inf" if f > 0 else "-inf"
        return f
    return value


def print_json(data: Any) -> None:
    json.dump(jsonable(data), sys.stdout, indent=1)
    sys.stdout.write("\n")


def format_table(headers: list[str], rows: list[list[Any]]) -> str:
    cells = [[str(h) for h in headers]] + [[str(c) for c in r] for r in rows]
    widths = [max(len(r[i]) for r in cells) for i in range(len(headers))]
    lines = ["  ".join(c.rjust(w) for c, w in zip(r, widths, strict=True)) for r in cells]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)


def policy_table(policy: np.ndarray, target: np.ndarray | None = None) -> str:
    S, A = policy.shape
    headers = ["state"] + [f"a{a}" for a in range(A)] + (["π†"] if target is not None else [])
    rows = []
    for s in range(S):
        row = [s] + [f"{policy[s, a]:.4f}" for a in range(A)]
        if target is not None:
            row.append(int(target[s]))
        rows.append(row)
    return format_table(headers, rows)
