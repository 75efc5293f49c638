"""The ``rdverify`` command line.

Each subcommand lives in its own module under :mod:`rdverify.cli.commands` and
exposes ``register(subparsers)``; they are discovered here, so adding a command
is adding a file.  Exit status: 0 success, 1 a check failed (verify, replay),
2 bad input (one line ``rdverify: error: …`` on stderr), 3 a solver failure.
With ``--json`` stdout is exactly one JSON document (:func:`rdverify.cli.output.json_stdout`).
"""

from __future__ import annotations

import argparse
import importlib
import pkgutil
import sys
from collections.abc import Sequence
from typing import NoReturn

from rdverify.core.blas import limit_blas_threads
from rdverify.core.errors import InvalidInput, SolverError


class ArgumentParser(argparse.ArgumentParser):
    """argparse, but usage errors are one line and exit 2."""

    def error(self, message: str) -> NoReturn:
        """Print ``rdverify: error: <message>`` on one line and exit with status 2."""
        fail(message)


def fail(message: str, status: int = 2) -> NoReturn:
    """Write ``rdverify: error: <message>`` (whitespace collapsed) to stderr and exit ``status``."""
    line = " ".join(str(message).split())
    sys.stderr.write(f"rdverify: error: {line}\n")
    raise SystemExit(status)


def build_parser() -> ArgumentParser:
    """The parser with every subcommand module of :mod:`rdverify.cli.commands` registered."""
    import rdverify.cli.commands as pkg

    parser = ArgumentParser(prog="rdverify", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for info in sorted(pkgutil.iter_modules(pkg.__path__), key=lambda m: m.name):
        if info.name.startswith("_"):
            continue
        module = importlib.import_module(f"rdverify.cli.commands.{info.name}")
        module.register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the ``rdverify`` command line; returns the exit status."""
    limit_blas_threads()
    parser = build_parser()
    args = parser.parse_args(argv)
    from rdverify.cli.output import json_stdout

    try:
        with json_stdout(bool(getattr(args, "json", False))):
            return int(args.func(args) or 0)
    except InvalidInput as exc:
        fail(str(exc), 2)
    except SolverError as exc:
        fail(str(exc), 3)
    except BrokenPipeError:  # e.g. piped into `head`
        sys.stderr.close()
        return 0
    except KeyboardInterrupt:
        sys.stderr.write("rdverify: interrupted\n")
        return 130
    return 0  # pragma: no cover


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
