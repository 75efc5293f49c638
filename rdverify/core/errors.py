"""Errors raised by rdverify.

Every error a user can cause is an :class:`InvalidInput` (a ``ValueError``), and
the CLI turns it into one line ``rdverify: error: ...`` with exit status 2.
A solver that does not reach a verified optimum raises :class:`SolverError`
(exit status 3); its numbers are never returned.
"""


class RdverifyError(Exception):
    """Base class of rdverify's own errors."""


class InvalidInput(RdverifyError, ValueError):
    """Bad input: shapes, probabilities, parameters, files."""


class SolverError(RdverifyError, RuntimeError):
    """A backend did not reach an optimal, verified solution."""

    def __init__(self, backend: str, status: str, detail: str = "") -> None:
        self.backend = backend
        self.status = status
        self.detail = detail
        msg = f"solver backend '{backend}' failed: status {status}"
        if detail:
            msg += f" ({detail})"
        super().__init__(msg)
