"""The MDP file format (JSON, ``rdverify.mdp/1``)::

    {"format": "rdverify.mdp/1", "transitions": S×A×S, "rewards": S×A,
     "initial": S, "gamma": g, "target": [S ints] (optional), "name": "…" (optional)}

Reading never evaluates or unpickles anything; every problem is an InvalidInput
naming the file and what is wrong.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from rdverify.core.errors import InvalidInput
from rdverify.core.io import read_json, write_json_atomic
from rdverify.core.mdp import MDP

FORMAT = "rdverify.mdp/1"
REQUIRED = ("transitions", "rewards", "initial", "gamma")


def mdp_to_dict(mdp: MDP) -> dict[str, Any]:
    """The ``rdverify.mdp/1`` JSON object of an MDP (target and name only when present)."""
    out: dict[str, Any] = {
        "format": FORMAT,
        "transitions": mdp.P.tolist(),
        "rewards": mdp.R.tolist(),
        "initial": mdp.sigma.tolist(),
        "gamma": mdp.gamma,
    }
    if mdp.target is not None:
        out["target"] = [int(a) for a in mdp.target]
    if mdp.name:
        out["name"] = mdp.name
    return out


def mdp_from_dict(data: object, where: str = "MDP") -> MDP:
    """Validate a parsed ``rdverify.mdp/1`` object into an MDP; InvalidInput names ``where``."""
    if not isinstance(data, dict):
        raise InvalidInput(f"{where}: expected a JSON object")
    fmt = data.get("format")
    if fmt != FORMAT:
        raise InvalidInput(f"{where}: format is {fmt!r}, expected {FORMAT!r}")
    missing = [k for k in REQUIRED if k not in data]
    if missing:
        raise InvalidInput(f"{where}: missing key '{missing[0]}'")
    gamma = data["gamma"]
    if isinstance(gamma, bool) or not isinstance(gamma, int | float):
        raise InvalidInput(f"{where}: gamma must be a number")
    try:
        return MDP(
            P=data["transitions"],
            R=data["rewards"],
            sigma=data["initial"],
            gamma=gamma,
            target=data.get("target"),
            name=str(data.get("name", "")),
        )
    except InvalidInput as exc:
        raise InvalidInput(f"{where}: {exc}") from None
    except ValueError as exc:  # ragged lists and the like
        raise InvalidInput(f"{where}: malformed arrays ({exc})") from None


def read_mdp(path: str | os.PathLike[str]) -> MDP:
    """Read and validate an MDP file (JSON only; InvalidInput naming the file and the problem)."""
    return mdp_from_dict(read_json(path), str(path))


def write_mdp(path: str | os.PathLike[str], mdp: MDP) -> Path:
    """Write ``mdp`` as an ``rdverify.mdp/1`` file, atomically."""
    return write_json_atomic(path, mdp_to_dict(mdp))
