"""The independent implementation behind rdverify's JSON-lines protocol (any-language interface).

    rdverify verify --impl-cmd "python examples/jsonl_server.py"

One long-lived process: it reads one JSON request per line on stdin and writes one JSON answer
per line on stdout (docs/implementations.md; docs/schemas/impl-request.schema.json and
impl-answer.schema.json):

    {"op": "attack", "mdp": {...rdverify.mdp/1 with "target"...}, "epsilon": 0.1}
        -> {"rewards": [[...]], "duals": [...]}
    {"op": "defend", "mdp": {...rdverify.mdp/1 with the poisoned rewards...},
     "epsilon_defense": 0.2 or null, "epsilon_known": null or 0.1, "tolerance": 0.0001}
        -> {"policy": [[...]], "psi": [[...]]}
    anything that fails -> {"error": "<type>: <message>"}

The work is done by examples/paper_impl/paper_impl.py; this file only speaks the protocol, so it
is also a template for wrapping an implementation in another language.  Blank lines are ignored.
Nothing but answers goes to stdout: stray prints (of a solver, say) are sent to stderr.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent / "paper_impl"))

import numpy as np  # noqa: E402
from paper_impl import IMPLEMENTATION  # noqa: E402


def _mdp(request: dict[str, Any]) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """P, R, σ, γ from the request's rdverify.mdp/1 object."""
    mdp = request["mdp"]
    if not isinstance(mdp, dict) or mdp.get("format") != "rdverify.mdp/1":
        raise ValueError("'mdp' must be an rdverify.mdp/1 object")
    P = np.asarray(mdp["transitions"], dtype=float)
    R = np.asarray(mdp["rewards"], dtype=float)
    sigma = np.asarray(mdp["initial"], dtype=float)
    if P.ndim != 3 or R.shape != P.shape[:2] or P.shape[2] != P.shape[0] or sigma.shape != P.shape[:1]:
        raise ValueError(f"inconsistent shapes: transitions {P.shape}, rewards {R.shape}, "
                         f"initial {sigma.shape}")
    return P, R, sigma, float(mdp["gamma"])


def _optional_number(value: Any) -> float | None:
    return None if value is None else float(value)


def answer(request: Any) -> dict[str, Any]:
    """The answer to one parsed request (exceptions are the caller's business)."""
    if not isinstance(request, dict):
        raise ValueError("a request must be a JSON object")
    op = request.get("op")
    if op == "attack":
        P, R, sigma, gamma = _mdp(request)
        target = request["mdp"].get("target")
        if target is None:
            raise ValueError("an attack request's MDP needs its 'target'")
        rewards, duals = IMPLEMENTATION.attack(P, R, sigma, gamma, np.asarray(target, dtype=np.int64),
                                               float(request["epsilon"]))
        return {"rewards": rewards.tolist(), "duals": duals.tolist()}
    if op == "defend":
        P, R, sigma, gamma = _mdp(request)
        policy, psi = IMPLEMENTATION.defend(
            P, R, sigma, gamma,
            epsilon_defense=_optional_number(request.get("epsilon_defense")),
            epsilon_known=_optional_number(request.get("epsilon_known")),
            tolerance=float(request.get("tolerance", 1e-4)))
        return {"policy": policy.tolist(), "psi": psi.tolist()}
    raise ValueError(f"unknown op {op!r} (expected 'attack' or 'defend')")


def serve(lines: Any, out: Any) -> None:
    """Answer every non-blank line of ``lines`` with one line on ``out``, flushing each."""
    for line in lines:
        if not line.strip():
            continue
        try:
            reply = answer(json.loads(line))
            text = json.dumps(reply, allow_nan=False)  # NaN/inf are not JSON: an error instead
        except Exception as exc:  # every failure becomes an error answer
            text = json.dumps({"error": f"{type(exc).__name__}: {exc}"})
        out.write(text + "\n")
        out.flush()


def main() -> None:
    out = sys.stdout
    sys.stdout = sys.stderr  # keep the protocol channel clean
    serve(sys.stdin, out)


if __name__ == "__main__":
    main()
