"""File I/O and plain-data conversion shared by every layer: atomic writes, JSON, text tables."""

from __future__ import annotations

import json
import math
import os
import tempfile
from enum import Enum
from pathlib import Path
from typing import Any

import numpy as np

from rdverify.core.errors import InvalidInput


def ensure_dir(path: str | os.PathLike[str], what: str) -> Path:
    """Create a directory to write into; :class:`InvalidInput` (not a traceback) when impossible."""
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise InvalidInput(f"{what} {p}: exists and is not a directory")
    try:
        p.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InvalidInput(f"{what} {p}: cannot create ({exc.strerror or exc})") from None
    if not os.access(p, os.W_OK):
        raise InvalidInput(f"{what} {p}: not writable")
    return p


def read_json(path: str | os.PathLike[str]) -> object:
    """Parse a JSON file; any problem is an :class:`InvalidInput` naming the file."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise InvalidInput(f"{p}: no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InvalidInput(f"{p}: cannot read ({exc.__class__.__name__})") from None
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise InvalidInput(f"{p}: not valid JSON ({exc.msg} at line {exc.lineno})") from None


def write_text_atomic(path: str | os.PathLike[str], text: str) -> Path:
    """Write text via a temporary file in the same directory and rename (readers never see a torn file)."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", dir=p.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, 0o644)  # mkstemp creates 0600; reports and MDP files are meant to be shared
        os.replace(tmp, p)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return p


def write_json_atomic(path: str | os.PathLike[str], data: object) -> Path:
    """Write ``data`` as indented JSON, atomically."""
    return write_text_atomic(path, json.dumps(data, indent=1) + "\n")


def jsonable(value: Any) -> Any:
    """numpy → plain JSON; ±inf and NaN become strings so the output stays valid JSON.

    Enum members (verdicts, kinds) become their plain values.
    """
    if isinstance(value, Enum):
        return jsonable(value.value)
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


def format_table(headers: list[str], rows: list[list[Any]]) -> str:
    """A right-aligned plain-text table with a dashed rule under the header."""
    cells = [[str(h) for h in headers]] + [[str(c) for c in r] for r in rows]
    widths = [max(len(r[i]) for r in cells) for i in range(len(headers))]
    lines = ["  ".join(c.rjust(w) for c, w in zip(r, widths, strict=True)) for r in cells]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)
