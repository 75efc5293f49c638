"""The MDP file format (JSON, ``rdverify.mdp/1``)::

    {"format": "rdverify.mdp/1", "transitions": S×A×S, "rewards": S×A,
     "initial": S, "gamma": g, "target": [S ints] (optional), "name": "…" (optional)}

Reading never evaluates or unpickles anything; every problem is an InvalidInput
naming the file and what is wrong.  Neither direction loops in Python over the S·A·S entries
(a 1000-state file has two million): the parsed lists go to numpy whole (the MDP converts
them), and :func:`mdp_text` formats each distinct number once (``repr``, so every float reads
back exactly) and writes one line per state.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from rdverify.core.errors import InvalidInput
from rdverify.core.io import read_json, write_text_atomic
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


DISTINCT_FRACTION = 0.5
"""Format each distinct number once when at most this fraction of an array's entries are distinct
(transition arrays repeat a few probabilities); otherwise the json module formats each row."""


def _rows_text(arr: np.ndarray) -> list[str]:
    """One compact JSON text per first index of ``arr`` (a 1-D array: one text in all)."""
    rows = arr.reshape(1, -1) if arr.ndim <= 1 else arr
    flat = np.ascontiguousarray(arr, dtype=float).reshape(-1)
    bits, inverse = np.unique(flat.view(np.int64), return_inverse=True)  # bits: −0.0 stays apart
    if bits.size > DISTINCT_FRACTION * max(1, flat.size):
        return [json.dumps(row.tolist(), separators=(",", ":")) for row in rows]
    text = np.array([repr(x) for x in bits.view(np.float64).tolist()], dtype=object)  # json's repr
    strings = text[inverse.reshape(-1)].reshape(rows.shape)
    return [_nested(row) for row in strings]


def _nested(strings: np.ndarray) -> str:
    if strings.ndim == 1:
        return "[" + ",".join(strings.tolist()) + "]"
    return "[" + ",".join(_nested(row) for row in strings) + "]"


def array_text(arr: np.ndarray, indent: str = " ") -> str:
    """A finite float array as JSON text: a vector on one line, else one line per first index."""
    arr = np.asarray(arr, dtype=float)
    if not np.all(np.isfinite(arr)):
        raise InvalidInput("cannot write non-finite numbers into an MDP file")
    rows = _rows_text(arr)
    if arr.ndim <= 1:
        return rows[0]
    inner = indent * 2
    return "[\n" + ",\n".join(inner + row for row in rows) + "\n" + indent + "]"


def mdp_text(mdp: MDP) -> str:
    """The ``rdverify.mdp/1`` file text of an MDP: the object of :func:`mdp_to_dict`, one key per
    line, one line per state in the arrays (it parses to exactly ``mdp_to_dict(mdp)``)."""
    fields = [("format", json.dumps(FORMAT)), ("transitions", array_text(mdp.P)),
              ("rewards", array_text(mdp.R)), ("initial", array_text(mdp.sigma)),
              ("gamma", json.dumps(mdp.gamma))]
    if mdp.target is not None:
        fields.append(("target", json.dumps([int(a) for a in mdp.target])))
    if mdp.name:
        fields.append(("name", json.dumps(mdp.name)))
    return "{\n" + ",\n".join(f" {json.dumps(k)}: {v}" for k, v in fields) + "\n}\n"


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
            P=data["transitions"],  # nested lists: MDP converts each with one np.asarray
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
    return write_text_atomic(path, mdp_text(mdp))
