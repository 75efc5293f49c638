"""Helpers shared by the CLI subcommands: parsing numbers and lists, printing results.

Also: ``--pipeline`` (:func:`add_pipeline_option`), the ``--json`` guarantee that stdout is one
JSON document (:func:`json_stdout`), summaries of long vectors and tables for text output
(:func:`summarise_rows`, :func:`vector_text`, :func:`pairs_text`) and progress of long runs on
stderr (:class:`Stages`).
"""

from __future__ import annotations

import argparse
import contextlib
import ctypes
import io
import json
import os
import shutil
import sys
import threading
import time
from collections.abc import Iterator, Sequence
from typing import Any, TextIO

import numpy as np

from rdverify.core.errors import InvalidInput
from rdverify.core.io import format_table, jsonable  # noqa: F401 (format_table: for the commands)


def parse_float(text: str, what: str) -> float:
    """``text`` as a float; InvalidInput naming ``what`` otherwise."""
    try:
        return float(text)
    except ValueError:
        raise InvalidInput(f"{what} must be a number, got '{text}'") from None


def parse_int_list(text: str, what: str) -> list[int]:
    """``"1, 0,1"`` → ``[1, 0, 1]``; InvalidInput naming ``what`` otherwise."""
    try:
        return [int(x) for x in text.replace(" ", "").split(",") if x != ""]
    except ValueError:
        raise InvalidInput(f"{what} must be a comma-separated list of integers, got '{text}'") from None


# ---------------------------------------------------------------- --json: one document on stdout

_PENDING: list[list[str]] = []
"""The JSON documents of the commands running under :func:`json_stdout` (innermost last)."""


def _flush_c_stdio() -> None:
    with contextlib.suppress(Exception):  # no C library: nothing buffered there
        ctypes.CDLL(None).fflush(None)


@contextlib.contextmanager
def json_stdout(active: bool = True) -> Iterator[None]:
    """With ``--json``, stdout is exactly the document :func:`print_json` prints.

    While the command runs, anything else bound for stdout — a library's ``print``, a solver's
    banner or log written by C/C++ to file descriptor 1, also in forked children — goes to
    stderr instead; the document is written to the real stdout when the command ends.
    """
    if not active:
        yield
        return
    real = sys.stdout
    with contextlib.suppress(Exception):
        real.flush()
    _flush_c_stdio()
    try:
        saved: int | None = os.dup(1)
    except OSError:  # no file descriptor 1 (closed): nothing to redirect
        saved = None
    if saved is not None:
        os.dup2(2, 1)
    sys.stdout = sys.stderr
    _PENDING.append([])
    try:
        yield
    finally:
        with contextlib.suppress(Exception):
            sys.stderr.flush()
        _flush_c_stdio()
        if saved is not None:
            os.dup2(saved, 1)
            os.close(saved)
        sys.stdout = real
        for text in _PENDING.pop():
            real.write(text)
        real.flush()


def print_json(data: Any) -> None:
    """Print ``data`` as indented JSON (numpy, ±inf and NaN made JSON-safe); under
    :func:`json_stdout` it is written to stdout when the command ends."""
    text = json.dumps(jsonable(data), indent=1) + "\n"
    if _PENDING:
        _PENDING[-1].append(text)
    else:
        sys.stdout.write(text)


# ---------------------------------------------------------------- --pipeline

AUTO = "auto"
"""``--pipeline auto``: the fastest pipeline that handles the input."""

DENSE = "dense"
"""The ``pipeline`` reported when ``--backend`` chose a backend of the dense core formulation."""


def add_pipeline_option(p: argparse.ArgumentParser, help: str, default: str | None = AUTO) -> None:
    """``--pipeline NAME|auto`` (a registered pipeline, see rdverify/pipelines/registry.py)."""
    p.add_argument("--pipeline", default=default, metavar="NAME|auto", help=help)


def check_pipeline(name: str, checked_only: bool = False) -> str:
    """``name`` if it is ``auto`` or a registered pipeline (checked by the suite, if asked)."""
    from rdverify.pipelines import checked_pipelines, get_pipeline

    if name == AUTO:
        return name
    get_pipeline(name)  # InvalidInput naming the choices
    if checked_only and name not in checked_pipelines():
        raise InvalidInput(f"--pipeline {name}: not checked by the property suite "
                           f"(choose from auto, {', '.join(checked_pipelines())})")
    return name


def pipeline_or_backend(pipeline: str, backend: str | None) -> str:
    """The ``--pipeline`` to use, or :data:`DENSE` for ``--backend``: never both (InvalidInput)."""
    name = check_pipeline(pipeline)
    if backend is not None:
        if name != AUTO:
            raise InvalidInput(f"give --pipeline or --backend, not both (--pipeline {name} "
                               f"--backend {backend}); --backend selects the dense pipeline's backend")
        return DENSE
    return name


def backend_text(backend: str) -> str:
    """``backend X``, naming the fallback when a fast path handed over (``a->b``)."""
    if "->" not in backend:
        return f"backend {backend}"
    first, *_, last = backend.split("->")
    return f"backend {backend} ({first} fell back to {last})"


# ---------------------------------------------------------------- summaries of long output

FULL_ROWS = 40
"""Text output prints a table in full up to this many rows, else its first and last rows."""
EDGE_ROWS = 5
"""First and last rows (vector entries, pairs) shown of a summarised table (vector, list)."""


def summarise_rows(rows: list[list[Any]], full: bool, what: str = "rows") -> tuple[list[list[Any]], str]:
    """(rows to print, a note or ""): every row if ``full`` or there are at most FULL_ROWS, else
    the first and last EDGE_ROWS with an ``…`` row between them and a note saying how many."""
    if full or len(rows) <= FULL_ROWS:
        return rows, ""
    width = len(rows[0])
    gap = ["…"] * width
    hidden = len(rows) - 2 * EDGE_ROWS
    note = f"({hidden} of {len(rows)} {what} not shown; --full prints every one)"
    return rows[:EDGE_ROWS] + [gap] + rows[-EDGE_ROWS:], note


def vector_text(values: Sequence[Any] | np.ndarray, full: bool = False) -> str:
    """``[1, 1, 0]``; a long vector as its first and last entries with its length."""
    items = [int(v) if isinstance(v, np.integer | int) else v for v in np.asarray(values).tolist()]
    if full or len(items) <= 2 * EDGE_ROWS + 2:
        return str(items)
    head = ", ".join(map(str, items[:EDGE_ROWS]))
    tail = ", ".join(map(str, items[-EDGE_ROWS:]))
    return f"[{head}, …, {tail}] ({len(items)} entries)"


def pairs_text(pairs: Sequence[Sequence[int]], full: bool = False) -> str:
    """``[[2, 0]]``; a long list of (s, a) pairs as its size and a few pairs."""
    items = [[int(s), int(a)] for s, a in pairs]
    if full or len(items) <= 2 * EDGE_ROWS + 2:
        return str(items)
    head = ", ".join(map(str, items[:EDGE_ROWS]))
    tail = ", ".join(map(str, items[-EDGE_ROWS:]))
    return f"{len(items)} pairs: [{head}, …, {tail}]"


# ---------------------------------------------------------------- progress on stderr

PROGRESS_DELAY = 2.0
"""Seconds before a command's progress appears (a short run shows none)."""


class Stages:
    """Progress of a long command on stderr, one line redrawn in place: the current stage and the
    elapsed time, from PROGRESS_DELAY seconds on, only when stderr is a terminal (never on
    stdout, never in a pipe or a log).  Use as a context manager; :meth:`stage` names each step.
    """

    def __init__(self, command: str, stream: TextIO | None = None, enabled: bool | None = None,
                 delay: float | None = None, every: float = 0.25) -> None:
        self.command = command
        self.stream = stream if stream is not None else sys.stderr
        if enabled is None:
            try:
                enabled = self.stream.isatty()
            except (AttributeError, ValueError):
                enabled = False
        self.enabled = bool(enabled)
        self.delay = PROGRESS_DELAY if delay is None else delay
        self.every = every
        self.started = time.monotonic()
        self.current = ""
        self.since = self.started
        self.done: list[tuple[str, float]] = []
        self.shown = False
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def __enter__(self) -> Stages:
        if self.enabled:
            self._thread = threading.Thread(target=self._run, name="rdverify-progress", daemon=True)
            self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stage("")
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
        if self.shown:
            with self._lock:
                self.stream.write("\r\x1b[K")
                self.stream.flush()

    def stage(self, name: str) -> None:
        """Start the stage ``name`` (the previous one ends)."""
        now = time.monotonic()
        with self._lock:
            if self.current:
                self.done.append((self.current, now - self.since))
            self.current, self.since = name, now
        if self.enabled:
            self._draw(now)

    def line(self, now: float | None = None) -> str:
        """The progress line: the current stage first, then the finished ones with their seconds."""
        now = time.monotonic() if now is None else now
        text = f"rdverify {self.command} [{now - self.started:.1f} s]: {self.current} …"
        if self.done:
            text += " (done: " + ", ".join(f"{name} {t:.1f} s" for name, t in self.done) + ")"
        return text

    def _width(self) -> int:
        try:
            columns = os.get_terminal_size(self.stream.fileno()).columns
        except (AttributeError, OSError, ValueError, io.UnsupportedOperation):
            columns = 0
        return max(40, (columns or shutil.get_terminal_size((100, 24)).columns) - 1)

    def _draw(self, now: float) -> None:
        if now - self.started < self.delay:
            return
        with self._lock:
            if not self.current:
                return
            self.stream.write("\r\x1b[K" + self.line(now)[:self._width()])
            self.stream.flush()
            self.shown = True

    def _run(self) -> None:
        while not self._stop.wait(self.every):
            self._draw(time.monotonic())


def print_summary(summary: dict[str, Any], as_json: bool, reports_dir: str) -> int:
    """Print a verify/hunt summary (one JSON document with ``--json``); the exit status 0 or 1."""
    from rdverify.campaign.summary import summary_text

    if as_json:
        print_json(summary)
    else:
        print(summary_text(summary))
        print(f"summary written to {reports_dir}/summary.json and summary.md")
    return 0 if summary["ok"] else 1


def add_implementation_options(p: argparse.ArgumentParser) -> None:
    """``--impl``, ``--impl-cmd``, ``--impl-xfails``, ``--impl-timeout`` (docs/implementations.md)."""
    g = p.add_argument_group("checking an external implementation (docs/implementations.md)")
    g.add_argument("--impl", default=None, metavar="SPEC",
                   help="implementation under test: module:object, path/to/file.py:object, or an "
                   "entry point of the group rdverify.implementations")
    g.add_argument("--impl-cmd", default=None, metavar="COMMAND",
                   help="implementation under test as a process speaking JSON lines on stdin/stdout")
    g.add_argument("--impl-xfails", default=None, metavar="FILE",
                   help="property ids the implementation is expected to fail (one per line, # comments)")
    g.add_argument("--impl-timeout", default="30", metavar="SECONDS",
                   help="per-call time limit for the implementation (default 30)")


def activate_implementation(args: argparse.Namespace) -> None:
    """Put the implementation the options name under test (nothing if they name none)."""
    from rdverify.suite.subject import activate

    timeout = parse_float(args.impl_timeout, "--impl-timeout")
    activate(args.impl, args.impl_cmd, args.impl_xfails, timeout)
