"""``certify``'s own run of the independent checker, on a second core while the certificate is built.

The checker's first stage (:func:`~rdverify.exact.check.prepare`: the instance validated, Φ by one
exact solve per neighbour, Φ_k = −μ_kc_k proved) depends on the certificate's instance alone, so a
forked process can run it while :func:`~rdverify.exact.certificate.certify` computes the exact
attack; it then receives the attack of R̄'s entry (:func:`~rdverify.exact.check.check_main_attack`,
step 3, while the defenses and the statement are computed), each other attack's and each
defense's entry as it is built (:func:`~rdverify.exact.check.check_attack`,
:func:`~rdverify.exact.check.check_defense_lp`) and finally the whole certificate (as
JSON text, the same bytes a file would hold), and runs the rest of
:func:`~rdverify.exact.check.check_certificate`.  The
verdict is the checker's in every case: the child's code is the checker's, on the certificate's
own data.  Only where this cannot run (a daemonic process — a pool worker — may not fork, or the
platform has no ``fork``), or for small instances (below CONCURRENT_MIN_PAIRS state–action pairs,
where forking costs more than it saves), the checker runs in-process after the build.  A child
that dies or fails outside the checker's own rejection is an infrastructure failure: the check
is then run again in-process, so it is never lost and never turned into a verdict.
"""

from __future__ import annotations

import json
import multiprocessing as mp
from typing import TYPE_CHECKING, Any

from rdverify.exact.check import (
    CheckedAttack,
    CheckedLP,
    Prepared,
    Rejected,
    check_attack,
    check_certificate,
    check_defense_lp,
    check_main_attack,
    prepare,
)

if TYPE_CHECKING:
    from multiprocessing.connection import Connection

CONCURRENT_MIN_PAIRS = 100
"""Instances with at least this many state–action pairs are checked concurrently (a 12-state,
5-action report certifies in about 0.4 s; forking and sending the certificate are not worth it)."""


def _child(conn: Connection, instance: object) -> None:
    """prepare(instance), then the parent's messages: ("attack", JSON) checks the attack of R̄,
    ("other", JSON) another attack, ("defense", JSON) a defense's LP against its R̂, ("cert", JSON)
    the whole certificate
    (answered, then the child ends), anything else ends it.  A stage that rejects is left to the
    full check, which then rejects with its own reason."""
    prepared: Prepared | None = None
    main: CheckedAttack | None = None
    lps: list[CheckedLP] = []
    others: list[CheckedAttack] = []
    try:
        prepared = prepare(instance)
    except Rejected:
        pass
    while True:
        kind, data = conn.recv()
        if kind in ("attack", "defense", "other"):
            try:
                if kind == "attack" and prepared is not None:
                    main = check_main_attack(prepared, json.loads(data))
                elif kind == "defense" and prepared is not None and main is not None:
                    lps.append(check_defense_lp(prepared, main, json.loads(data), lps))
                elif kind == "other" and prepared is not None and main is not None:
                    others.append(check_attack(prepared, main, json.loads(data)))
            except Rejected:
                pass
            continue
        if kind != "cert":
            return
        try:
            check_certificate(json.loads(data), prepared, main, lps, others)
            conn.send(("ok", ""))
        except Rejected as exc:
            conn.send(("rejected", str(exc)))
        except Exception as exc:  # reported to the parent, which checks again in-process
            conn.send(("error", f"{type(exc).__name__}: {exc}"))
        return


class ConcurrentCheck:
    """A checker process started on an instance; :meth:`check` hands it the certificate."""

    def __init__(self, instance: object) -> None:
        ctx = mp.get_context("fork")
        self._conn, child = ctx.Pipe()
        self._proc = ctx.Process(target=_child, args=(child, instance), daemon=True)
        self._proc.start()
        child.close()

    def attack(self, data: dict[str, Any]) -> None:
        """Hand over the certificate's entry of the attack of R̄, as soon as it is built."""
        try:
            self._conn.send(("attack", json.dumps(data)))
        except OSError:
            pass  # a dead child: check() finds out and checks in-process

    def other_attack(self, name: str, entry: dict[str, Any], rewards: dict[str, Any]) -> None:
        """Hand over another attack's certificate entry, with the reward tables made so far."""
        try:
            self._conn.send(("other", json.dumps({"name": name, "entry": entry, "rewards": rewards})))
        except OSError:
            pass  # a dead child: check() finds out and checks in-process

    def defense(self, data: dict[str, Any]) -> None:
        """Hand over a defense's certificate entry, as soon as it is built."""
        try:
            self._conn.send(("defense", json.dumps(data)))
        except OSError:
            pass  # a dead child: check() finds out and checks in-process

    def check(self, cert: dict[str, Any]) -> None:
        """Raise :class:`Rejected` if the checker rejects ``cert``; a failed child (no answer, or an
        error outside the checker's rejections) means the check runs again here."""
        try:
            self._conn.send(("cert", json.dumps(cert)))
            status, message = self._conn.recv()
        except (EOFError, OSError):
            status, message = "error", "the checker process ended without an answer"
        finally:
            self.close()
        if status == "rejected":
            raise Rejected(message)
        if status != "ok":
            check_certificate(cert)

    def close(self) -> None:
        """Stop the child (cancelling its check if it still waits for a certificate)."""
        if self._proc.is_alive():
            try:
                self._conn.send(("cancel", ""))
            except OSError:
                pass
            self._proc.join(timeout=1.0)
            if self._proc.is_alive():
                self._proc.terminate()
                self._proc.join()
        self._conn.close()


def start(instance: dict[str, Any]) -> ConcurrentCheck | None:
    """A concurrent checker for this certificate instance, or None where it cannot or should not run."""
    pairs = int(instance.get("states", 0)) * int(instance.get("actions", 0))
    if pairs < CONCURRENT_MIN_PAIRS or mp.current_process().daemon:
        return None
    if "fork" not in mp.get_all_start_methods():
        return None
    return ConcurrentCheck(instance)
