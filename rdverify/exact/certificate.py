"""``rdverify.certificate/1``: certify a failure report exactly (issue 11, items 1–4).

:func:`certify` reads a report's instance and one pipeline's float answers (the hints), builds
the exact instance, the exact attack and defenses and the property's exact statement, and returns
the certificate: every datum the independent checker (:mod:`rdverify.exact.check`) needs, the
checks with their exact margins, and the verdict — ``certified counterexample`` (exact margin < 0),
``not a counterexample`` (exact margin ≥ 0: the float failure was numerical) or ``not certified``
(with the reason).  Before it is returned the certificate is re-verified by the checker.
Rationals are strings ``"p/q"``; the file is written atomically (``rdverify.core.io``).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from rdverify.core.errors import InvalidInput
from rdverify.core.io import read_json, write_json_atomic
from rdverify.exact import selfcheck
from rdverify.exact.check import FORMAT, NOT_CERTIFIED, check_certificate, verdict_of
from rdverify.exact.defense import ExactDefense
from rdverify.exact.instance import ExactInstance, from_case
from rdverify.exact.mdp import is_deterministic
from rdverify.exact.quantities import Builder, NotCertified, unpoisoned_instance
from rdverify.exact.rational import decimal, exact, parse, text, texts
from rdverify.exact.statements import STATEMENTS, derived_instance

LOOSE_TOLERANCES = {0.1: "@0.1"}
"""Defense tolerances other than the case's that a statement uses, and their name suffix."""


def _hints(
    report: dict[str, Any], pipeline: str | None
) -> tuple[str, list[int], dict[tuple[str, str], list[float]]]:
    """(pipeline, attack active-set guess, ψ_max hints by (mode, suffix)) from one pipeline's solves."""
    computed = report.get("computed", {})
    if not isinstance(computed, dict) or not computed:
        return "", [], {}
    pipes = [p for p in report.get("violating_pipelines", []) if p in computed] or list(computed)
    pipe = pipeline or pipes[0]
    if pipe not in computed:
        raise InvalidInput(f"the report has no computed solves for pipeline '{pipe}'")
    entry = computed[pipe]
    guess: list[int] = []
    tol = float(report.get("accuracy", {}).get("verify_tolerance", 1e-6))
    for att in entry.get("attacks", []):
        if "input_rewards" not in att:
            guess = [
                k for k, lam in enumerate(att.get("duals", [])) if isinstance(lam, float | int) and lam > tol
            ]
            break
    case_tol = report["instance"].get("tolerance")
    psi: dict[tuple[str, str], list[float]] = {}
    for d in entry.get("defenses", []):
        suffix = "" if d.get("tolerance") == case_tol else LOOSE_TOLERANCES.get(d.get("tolerance"), None)
        if suffix is None or not isinstance(d.get("psi_max"), list):
            continue
        psi.setdefault((str(d.get("mode")), suffix), [float(x) for row in d["psi_max"] for x in row])
    return pipe, guess, psi


def _policy_json(pi: Any) -> Any:
    return list(pi) if is_deterministic(pi) else [texts(row) for row in pi]


def _table(inst: ExactInstance, flat: Any) -> list[list[str]]:
    A = inst.n_actions
    return [texts(flat[s * A : (s + 1) * A]) for s in range(inst.n_states)]


def _attack_json(inst: ExactInstance, b: Builder, name: str) -> dict[str, Any]:
    a = b.attacks[name]
    return {
        "rewards": b.attack_rewards[name],
        "epsilon": text(a.epsilon),
        "poisoned": _table(inst, a.poisoned),
        "duals": texts(a.duals or ()),
        "active_set_steps": a.steps,
        "tight": list(a.tight),
        "unique_duals": a.unique_duals,
    }


def _defense_json(inst: ExactInstance, d: ExactDefense) -> dict[str, Any]:
    return {
        "mode": d.mode,
        "tolerance": text(d.tolerance),
        "epsilon": text(d.epsilon),
        "epsilon_hat": text(d.epsilon_hat),
        "theta": list(d.theta),
        "psi": _table(inst, d.psi),
        "y": texts(d.y or ()),
        "w": texts(d.w or ()),
        "objective": text(d.objective) if d.objective is not None else None,
        "unique": d.unique,
        "pivots": d.pivots,
        "float_pivots": d.float_pivots,
        "phase1": d.phase1,
    }


def _hand_over(
    checker: selfcheck.ConcurrentCheck, inst: ExactInstance, made: dict[str, dict[str, Any]]
) -> Callable[[str, ExactDefense], None]:
    """Builder.on_defense: a defense's certificate entry, made once, to ``made`` and the checker."""

    def hand_over(name: str, d: ExactDefense) -> None:
        made[name] = _defense_json(inst, d)
        checker.defense(made[name])

    return hand_over


def _hand_over_attack(
    checker: selfcheck.ConcurrentCheck, inst: ExactInstance, b: Builder
) -> Callable[[str], None]:
    """Builder.on_attack: another attack's certificate entry and the reward tables so far."""

    def hand_over(name: str) -> None:
        checker.other_attack(name, _attack_json(inst, b, name), _reward_specs(b))

    return hand_over


def _reward_specs(b: Builder) -> dict[str, Any]:
    return {k: v for k, v in b.rewards.items() if k not in ("R_bar", "R_hat")}


def certify(report: object, pipeline: str | None = None) -> dict[str, Any]:
    """The certificate of a ``rdverify.report/1`` object (already parsed)."""
    if not isinstance(report, dict) or report.get("format") != "rdverify.report/1":
        raise InvalidInput("certify: expected a rdverify.report/1 failure report")
    start = time.perf_counter()
    prop = report.get("property", {})
    prop_id = str(prop.get("id", ""))
    inst = from_case(report.get("instance"))
    pipe, guess, psi_hints = _hints(report, pipeline)
    cert: dict[str, Any] = {
        "format": FORMAT,
        "property": {k: prop.get(k) for k in ("id", "kind", "claim", "statement")},
        "report": {"id": report.get("id"), "hash": report.get("hash"), "pipeline": pipe},
        "instance": inst.to_dict(),
        "attacks": {},
        "rewards": {},
        "defenses": {},
        "policies": {},
        "quantities": {},
        "checks": [],
        "depends": [],
        "unique": {},
    }
    statement = STATEMENTS.get(prop_id)
    checker: selfcheck.ConcurrentCheck | None = None
    defense_json: dict[str, dict[str, Any]] = {}  # certificate entries made for the checker

    try:
        if statement is None:
            raise NotCertified(
                f"property '{prop_id}' has no exact statement (float-only; docs/certificates.md)"
            )
        feasible = None
        if derived_instance(prop_id, inst.extra):
            inst, feasible = unpoisoned_instance(inst, guess)
            guess = []  # A(R̄) = R̄ for the derived R̄: λ = 0
            cert["instance"] = inst.to_dict()
        checker = selfcheck.start(cert["instance"])  # the checker's instance stage, meanwhile
        b = Builder(inst, guess, psi_hints, feasible)
        if checker is not None:
            checker.attack(_attack_json(inst, b, "R_bar"))  # and the attack of R̄, meanwhile
            b.on_defense = _hand_over(checker, inst, defense_json)  # and each defense's LP
            b.on_attack = _hand_over_attack(checker, inst, b)  # and each other attack
        statement(b)
    except NotCertified as exc:
        if checker is not None:
            checker.close()
        cert.update(
            verdict=NOT_CERTIFIED,
            reason=str(exc),
            margin={"fraction": None, "decimal": None},
            seconds=round(time.perf_counter() - start, 3),
        )
        return cert
    except BaseException:
        if checker is not None:
            checker.close()
        raise
    cert["attacks"] = {name: _attack_json(inst, b, name) for name in b.attacks}
    cert["rewards"] = _reward_specs(b)
    cert["defenses"] = {
        name: defense_json.get(name) or _defense_json(inst, d) for name, d in b.defenses.items()
    }
    cert["policies"] = {name: b.policy_specs.get(name, _policy_json(pi)) for name, pi in b.policies.items()}
    cert["quantities"] = b.quantities
    cert["checks"] = b.checks
    cert["depends"] = sorted(b.depends)
    unique = {
        "lambda": b.main_attack.unique_duals,
        **{f"defense:{n}": d.unique for n, d in b.defenses.items()},
    }
    cert["unique"] = {k: unique[k] for k in sorted(unique)}
    if "lambda" in b.depends:
        cert["theta_lambda"] = b.theta_lambda()
    results = [(c["met"], c["strict"], None if c["value"] is None else parse(c["value"])) for c in b.checks]
    verdict, margin, reason = verdict_of(results, cert["depends"], unique)
    cert.update(
        verdict=verdict,
        reason=reason,
        margin={
            "fraction": None if margin is None else text(margin),
            "decimal": None if margin is None else decimal(margin),
        },
    )
    # the independent checker must agree before anyone sees the verdict
    if checker is not None:
        checker.check(cert)
    else:
        check_certificate(cert)
    cert["seconds"] = round(time.perf_counter() - start, 3)
    return cert


def certify_file(path: str | Path, pipeline: str | None = None) -> dict[str, Any]:
    return certify(read_json(path), pipeline)


def write_certificate(path: str | Path, cert: dict[str, Any]) -> Path:
    return write_json_atomic(path, cert)


def summary_line(cert: dict[str, Any]) -> dict[str, Any]:
    """The verdict and exact margin as they go into reports and summaries."""
    return {
        "verdict": cert["verdict"],
        "margin": cert["margin"]["fraction"],
        "margin_decimal": cert["margin"]["decimal"],
        "reason": cert.get("reason", ""),
    }


__all__ = ["certify", "certify_file", "write_certificate", "summary_line", "exact"]


AUTO_MAX_PAIRS = 60
"""Automatic certification (reports of verify / hunt / replay) runs on instances with S·A at most
this; a larger one is recorded as ``not certified`` with the command that certifies it."""


def certification(report: dict[str, Any]) -> dict[str, Any]:
    """The verdict and exact margin of a report, for the report itself and the run summary; never
    raises (a failure to certify is the verdict ``not certified`` with its reason)."""
    par = report.get("parameters", {})
    pairs = int(par.get("states", 0)) * int(par.get("actions", 0))
    if pairs > AUTO_MAX_PAIRS:
        return {"verdict": NOT_CERTIFIED, "margin": None, "margin_decimal": None, "seconds": 0.0,
                "reason": f"S·A = {pairs} > {AUTO_MAX_PAIRS}: not certified automatically; "
                          "run `rdverify certify REPORT`"}
    try:
        cert = certify(report)
    except InvalidInput as exc:
        return {"verdict": NOT_CERTIFIED, "margin": None, "margin_decimal": None, "seconds": 0.0,
                "reason": str(exc)}
    return {**summary_line(cert), "seconds": cert.get("seconds", 0.0)}
