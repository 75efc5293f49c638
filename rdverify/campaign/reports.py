"""Failure reports: one self-contained, replayable JSON file (and a readable .md) per counterexample.

Whenever a property fails — under ``pytest``, ``rdverify verify`` or ``rdverify
hunt`` — :func:`write_report` stores ``<dir>/failures/<property-id>-<hash>.json``
and ``.md`` beside it.  The hash is over the content that identifies the
counterexample (property, instance, solver accuracy), so a rerun that finds the
same shrunk example rewrites the same file instead of piling up duplicates.

A report holds (format ``rdverify.report/1``): the property's metadata; the
shrunk instance (a ``rdverify.case/1`` object whose ``mdp`` is an MDP file with
the true rewards R̄ and the target π†, plus ε†, εD, the tight-set tolerance and
claim-specific extras); the solver accuracy and the verification tolerances
derived from it; each pipeline's outcome (verdict, margin, every value the check
recorded — both sides of the inequality); the computed quantities of the
docs/design.md arrows on each pipeline (R̂ and λ, πD, ψ_max, ε̂, Θ, the scores,
solver statuses and residuals); library versions; the Hypothesis seed and
reproduce blob; and the command that replays it.

Both files are written atomically (temporary file, then rename).  Reading a
report (:func:`read_report`) parses JSON only and validates it; nothing is ever
unpickled or evaluated.
"""

from __future__ import annotations

import hashlib
import importlib.metadata
import json
import math
import os
import platform
import re
import subprocess
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from rdverify.core.errors import InvalidInput, SolverError
from rdverify.core.io import jsonable, read_json, write_text_atomic
from rdverify.core.occupancy import score
from rdverify.core.tolerances import Accuracy
from rdverify.suite.case import Case, case_from_dict
from rdverify.suite.context import Context
from rdverify.suite.property import Outcome, Property, Verdict
from rdverify.suite.subject import subject

if TYPE_CHECKING:
    from rdverify.pipelines.attack import Attack
    from rdverify.pipelines.defense import Defense
    from rdverify.suite.runner import Failure

REPORT_FORMAT = "rdverify.report/1"
SCHEMA_VERSION = 1
DEFAULT_DIR = Path("reports")
FAILURES = "failures"
HASH_LENGTH = 12
LIBRARIES = ("rdverify", "numpy", "scipy", "cvxpy", "clarabel", "piqp", "highspy", "hypothesis")


# ---------------------------------------------------------------- identity and names


def content_hash(prop_id: str, case: Case, accuracy: Accuracy) -> str:
    """Short hash of what identifies a counterexample: property, instance, solver accuracy."""
    key = {"property": prop_id, "case": jsonable(case.to_dict()), "solver_eps": accuracy.eps}
    text = json.dumps(key, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:HASH_LENGTH]


def safe_name(prop_id: str) -> str:
    """``prop_id`` with every character outside ``[A-Za-z0-9_.-]`` replaced by ``_`` (a file name)."""
    return re.sub(r"[^A-Za-z0-9_.-]", "_", prop_id)


def report_path(reports_dir: str | os.PathLike[str], prop_id: str, digest: str) -> Path:
    """``<reports_dir>/failures/<property-id>-<hash>.json``."""
    return Path(reports_dir) / FAILURES / f"{safe_name(prop_id)}-{digest}.json"


def display_path(path: str | os.PathLike[str]) -> str:
    """The path relative to the working directory when inside it (for commands), else absolute."""
    p = Path(path).absolute()
    try:
        return str(p.relative_to(Path.cwd()))
    except ValueError:
        return str(p)


# ---------------------------------------------------------------- environment


def _version(name: str) -> str:
    try:
        return importlib.metadata.version(name)
    except importlib.metadata.PackageNotFoundError:
        return "not installed"


@lru_cache(maxsize=1)
def versions() -> dict[str, str]:
    """Python, platform and the versions of rdverify, its solvers and Hypothesis."""
    out = {"python": platform.python_version(), "platform": platform.platform()}
    out.update({name: _version(name) for name in LIBRARIES})
    out["git_commit"] = _git_commit()
    return out


def _git_commit() -> str:
    here = Path(__file__).resolve().parent
    try:
        res = subprocess.run(["git", "rev-parse", "HEAD"], cwd=here, capture_output=True, text=True,
                             timeout=5, check=False)
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return res.stdout.strip() if res.returncode == 0 else "unknown"


# ---------------------------------------------------------------- computed quantities


def _pairs(pairs: Iterable[tuple[int, int]]) -> list[list[int]]:
    return [[int(s), int(a)] for s, a in pairs]


def attack_record(pipeline: str, att: Attack, case: Case) -> dict[str, Any]:
    """R̂, λ and the solver's certificate of one attack solve."""
    rec: dict[str, Any] = {
        "pipeline": pipeline,
        "backend": att.backend,
        "status": att.status,
        "epsilon": att.epsilon,
        "poisoned_rewards": att.poisoned,
        "duals": att.duals,
        "neighbours": _pairs(att.nb.pairs),
        "distance": att.distance,
        "residuals": att.residuals,
        "solve_time": att.solve_time,
    }
    if not np.array_equal(att.mdp.R, case.mdp.R):
        rec["input_rewards"] = att.mdp.R
    return rec


def defense_record(pipeline: str, dfn: Defense, case: Case) -> dict[str, Any]:
    """πD, ψ_max, ε̂, Θ and the scores (true R̄ and poisoned R̂) of one defense solve."""
    rec: dict[str, Any] = {
        "pipeline": pipeline,
        "backend": dfn.backend,
        "status": dfn.status,
        "mode": dfn.mode,
        "epsilon": dfn.epsilon,
        "epsilon_defense": dfn.epsilon_defense,
        "tolerance": dfn.tolerance,
        "epsilon_hat": dfn.epsilon_hat,
        "tight_set": _pairs(dfn.tight_set),
        "policy": dfn.policy,
        "psi_max": dfn.psi,
        "objective": dfn.objective,
        "residuals": dfn.residuals,
        "solve_time": dfn.solve_time,
    }
    try:
        rec["scores"] = {
            "rho_hat_piD": dfn.objective,
            "rho_bar_piD": score(case.mdp, dfn.policy),
            "rho_hat_target": score(dfn.mdp, case.target),
            "rho_bar_target": score(case.mdp, case.target),
        }
    except (InvalidInput, ValueError, np.linalg.LinAlgError) as exc:
        rec["scores"] = {"error": str(exc)}
    return rec


def _record_context(ctx: Context, case: Case, entry: dict[str, Any]) -> dict[str, Any]:
    """Complete the default arrows Case → Attack → Defense (memoised) and record every solve."""
    for step in (ctx.attack, ctx.defense):
        try:
            step()
        except SolverError as exc:
            entry["errors"].append(str(exc))
        except Exception as exc:  # noqa: BLE001 — a report must be written whatever happens
            entry["errors"].append(f"{type(exc).__name__}: {exc}")
    entry["attacks"] = [attack_record(pipe, att, case) for pipe, att in ctx.computed_attacks()]
    entry["defenses"] = [defense_record(pipe, dfn, case) for pipe, dfn in ctx.computed_defenses()]
    return entry


def capture(prop: Property, case: Case, accuracy: Accuracy, pipelines: list[str],
            contexts: list[Context] | None = None) -> dict[str, Any]:
    """Every attack/defense the check computed on each pipeline, read from the contexts it ran
    with (``contexts``), or else from a re-run of the check; plus the default arrows."""
    given = {ctx.pipeline: ctx for ctx in contexts or []}
    out: dict[str, Any] = {}
    for pipe in pipelines:
        entry: dict[str, Any] = {"errors": []}
        ctx = given.get(pipe)
        if ctx is None:
            ctx = Context(case, pipe, accuracy)
            try:
                prop.check(case, ctx)
            except SolverError as exc:
                entry["errors"].append(str(exc))
            except Exception as exc:  # noqa: BLE001 — a report must be written whatever the check does
                entry["errors"].append(f"{type(exc).__name__}: {exc}")
        out[pipe] = _record_context(ctx, case, entry)
    return out


def outcome_record(o: Outcome) -> dict[str, Any]:
    """One outcome as report JSON: pipeline, verdict, margin, branch, message, values."""
    return {"pipeline": o.pipeline, "verdict": o.verdict, "margin": o.margin, "branch": o.branch,
            "message": o.message, "values": o.values}


# ---------------------------------------------------------------- building and writing


def build_report(failure: Failure, path: Path, mode: str = "", profile: str = "") -> dict[str, Any]:
    """The JSON-ready report of a runner :class:`~rdverify.suite.runner.Failure`."""
    prop, case, acc = failure.prop, failure.case, failure.accuracy
    pipelines = [o.pipeline for o in failure.outcomes]
    scale = case.mdp.scale + case.epsilon
    data = {
        "format": REPORT_FORMAT,
        "schema_version": SCHEMA_VERSION,
        "id": path.stem,
        "hash": path.stem.rsplit("-", 1)[-1],
        "property": prop.to_dict(),
        "instance": case.to_dict(),
        "parameters": {
            "epsilon": case.epsilon,
            "epsilon_defense": case.epsilon_defense,
            "tight_set_tolerance": case.tolerance,
            "states": case.mdp.n_states,
            "actions": case.mdp.n_actions,
            "gamma": case.mdp.gamma,
            "target": [int(a) for a in case.target],
            "family": case.family,
        },
        "accuracy": {
            "solver_eps": acc.eps,
            "verify_tolerance": acc.verify(scale),
            "claim_tolerance": acc.claim(scale),
            "scale": scale,
        },
        "pipelines": pipelines,
        "violating_pipelines": [o.pipeline for o in failure.outcomes if o.verdict == Verdict.VIOLATION],
        "outcomes": [outcome_record(o) for o in failure.outcomes],
        "computed": capture(prop, case, acc, pipelines, failure.contexts),
        "found_by": {
            "mode": mode,
            "profile": profile,
            "shrunk": failure.shrunk,
            "seed": failure.seed,
            "reproduce_blob": failure.blob,
        },
        "versions": versions(),
        "implementation": None if subject() is None else subject().record(),  # type: ignore[union-attr]
        "replay": f"rdverify replay {display_path(path)}",
        "written": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
    }
    report: dict[str, Any] = jsonable(data)
    report["certification"] = certification_of(report)
    return report


def certification_of(report: dict[str, Any]) -> dict[str, Any]:
    """The exact certificate's verdict and margin (docs/certificates.md); a report is written whatever
    happens, so an unexpected error is recorded as ``not certified`` with the error."""
    from rdverify.exact.certificate import certification

    try:
        return certification(report)
    except Exception as exc:  # noqa: BLE001 — a report must be written whatever happens
        return {"verdict": "not certified", "margin": None, "margin_decimal": None, "seconds": 0.0,
                "reason": f"{type(exc).__name__}: {exc}"}


def write_report(failure: Failure, reports_dir: str | os.PathLike[str] = DEFAULT_DIR, mode: str = "",
                 profile: str = "") -> Path:
    """Write the JSON report and its Markdown twin; returns the JSON path (same content, same path)."""
    digest = content_hash(failure.prop.id, failure.case, failure.accuracy)
    path = report_path(reports_dir, failure.prop.id, digest)
    data = build_report(failure, path, mode, profile)
    write_text_atomic(path, json.dumps(data, indent=1) + "\n")
    write_text_atomic(path.with_suffix(".md"), render_markdown(data))
    return path


def report_hook(reports_dir: str | os.PathLike[str] = DEFAULT_DIR, mode: str = "",
                written: Callable[[Path], None] | None = None) -> Callable[[Failure], None]:
    """A runner failure hook writing reports into ``reports_dir`` (``written(path)`` is told each one).

    A counterexample this hook has already written (same content hash) is not rebuilt: a hunt
    that keeps re-finding the same shrunk example does not spend its time rewriting it.
    """
    done: set[Path] = set()

    def hook(failure: Failure) -> None:
        from rdverify.suite.profiles import current

        digest = content_hash(failure.prop.id, failure.case, failure.accuracy)
        path = report_path(reports_dir, failure.prop.id, digest)
        if path not in done or not path.exists():
            path = write_report(failure, reports_dir, mode, current())
            done.add(path)
        if written is not None:
            written(path)

    return hook


# ---------------------------------------------------------------- Markdown


def _fmt(x: Any) -> str:
    if isinstance(x, float):
        return f"{x:.6g}"
    if isinstance(x, list | dict):
        return "`" + json.dumps(x, separators=(",", ":")) + "`"
    return str(x)


def _certification_lines(cert: dict[str, Any] | None) -> list[str]:
    if not cert:
        return []
    line = f"**Exact certification**: {cert['verdict']}"
    if cert.get("margin_decimal") is not None:
        line += f", exact margin ≈ {cert['margin_decimal']}"
    if cert.get("reason"):
        line += f" ({cert['reason']})"
    return [line + " — `rdverify certify` writes the certificate.", ""]


def render_markdown(data: dict[str, Any]) -> str:
    """A readable summary of a report (the JSON is the authoritative copy)."""
    prop, par, acc = data["property"], data["parameters"], data["accuracy"]
    found = data["found_by"]
    lines = [
        f"# {prop['id']}: {prop['claim']} ({prop['kind']})",
        "",
        f"**Statement** ({prop['label']}): {prop['statement']}",
        "",
        f"Violated on {', '.join(data['violating_pipelines']) or 'no pipeline'} "
        f"(of {', '.join(data['pipelines'])}).",
        "",
        "Replay:",
        "",
        "```bash",
        data["replay"],
        "```",
        "",
        *_certification_lines(data.get("certification")),
        "## Instance",
        "",
        f"- family `{par['family']}`, S = {par['states']}, A = {par['actions']}, γ = {par['gamma']}",
        f"- ε† = {par['epsilon']}, εD = {par['epsilon_defense']}, "
        f"tight-set tolerance = {par['tight_set_tolerance']}",
        f"- target π† = {par['target']}",
        f"- extra: {_fmt(data['instance'].get('extra', {}))}",
        f"- solver accuracy {acc['solver_eps']:g}; claim tolerance {acc['claim_tolerance']:.3g}, "
        f"verification tolerance {acc['verify_tolerance']:.3g} (scale {acc['scale']:.4g})",
        "",
        "True rewards R̄ (rows: states, columns: actions):",
        "",
        "```",
        *(" ".join(f"{v:10.5f}" for v in row) for row in data["instance"]["mdp"]["rewards"]),
        "```",
        "",
        "## Outcomes",
        "",
        "| pipeline | verdict | margin | branch | message |",
        "|---|---|---|---|---|",
    ]
    for o in data["outcomes"]:
        lines.append(f"| {o['pipeline']} | {o['verdict']} | {_fmt(o['margin'])} | {o['branch']} | "
                     f"{o['message']} |")
    for o in data["outcomes"]:
        if o["values"]:
            lines += ["", f"Values on {o['pipeline']}:", ""]
            lines += [f"- {k} = {_fmt(v)}" for k, v in o["values"].items()]
    lines += ["", "## Computed quantities", ""]
    for pipe, entry in data["computed"].items():
        lines.append(f"### {pipe}")
        lines.append("")
        for err in entry.get("errors", []):
            lines.append(f"- error: {err}")
        for a in entry.get("attacks", []):
            lines.append(f"- attack ({a['backend']}, {a['status']}): ‖R̂ − R̄‖₂ = {_fmt(a['distance'])}, "
                         f"R̂ = {_fmt(a['poisoned_rewards'])}, residuals {_fmt(a['residuals'])}")
        for d in entry.get("defenses", []):
            sc = d.get("scores", {})
            lines.append(f"- defense ({d['backend']}, {d['status']}, {d['mode']}): "
                         f"ε̂ = {_fmt(d['epsilon_hat'])}, Θ = {_fmt(d['tight_set'])}, "
                         f"πD = {_fmt(d['policy'])}, scores {_fmt(sc)}, "
                         f"residuals {_fmt(d['residuals'])}")
        lines.append("")
    lines += [
        "## Provenance",
        "",
        f"- found by `{found['mode'] or 'python'}` (profile {found['profile'] or '?'}), "
        f"shrunk: {found['shrunk']}, seed: {found['seed']}",
        f"- Hypothesis reproduce blob: `{found['reproduce_blob']}`",
        "- versions: " + ", ".join(f"{k} {v}" for k, v in data["versions"].items()),
        f"- written {data['written']}",
        "",
    ]
    return "\n".join(lines)


# ---------------------------------------------------------------- reading


@dataclass(frozen=True)
class Report:
    """A validated report read from disk."""

    path: Path
    data: dict[str, Any]
    property_id: str
    case: Case
    accuracy: Accuracy

    @property
    def kind(self) -> str:
        """The property's kind as the report recorded it."""
        return str(self.data["property"].get("kind", ""))

    @property
    def violating_pipelines(self) -> list[str]:
        """The pipelines the report found the violation on."""
        return [str(p) for p in self.data.get("violating_pipelines", [])]


def _invalid(path: Path, what: str) -> InvalidInput:
    return InvalidInput(f"{path}: not a valid rdverify report ({what})")


def validate_report(data: object, path: Path) -> Report:
    """Check the structure of parsed report JSON; InvalidInput naming the first problem."""
    if not isinstance(data, dict):
        raise _invalid(path, "expected a JSON object")
    fmt = data.get("format")
    if fmt != REPORT_FORMAT:
        raise _invalid(path, f"format is {fmt!r}, expected {REPORT_FORMAT!r}")
    for key in ("property", "instance", "accuracy", "outcomes"):
        if key not in data:
            raise _invalid(path, f"missing key '{key}'")
    prop = data["property"]
    if not isinstance(prop, dict) or not isinstance(prop.get("id"), str) or not prop["id"]:
        raise _invalid(path, "'property' must be an object with a string 'id'")
    acc = data["accuracy"]
    eps = acc.get("solver_eps") if isinstance(acc, dict) else None
    if isinstance(eps, bool) or not isinstance(eps, int | float) or not (0 < eps < 1) or math.isnan(eps):
        raise _invalid(path, "'accuracy.solver_eps' must be a number in (0, 1)")
    if not isinstance(data["outcomes"], list) or not all(isinstance(o, dict) for o in data["outcomes"]):
        raise _invalid(path, "'outcomes' must be a list of objects")
    vp = data.get("violating_pipelines", [])
    if not isinstance(vp, list) or not all(isinstance(p, str) for p in vp):
        raise _invalid(path, "'violating_pipelines' must be a list of strings")
    try:
        case = case_from_dict(data["instance"])
    except InvalidInput as exc:
        raise _invalid(path, f"instance: {exc}") from None
    except (TypeError, ValueError, OverflowError) as exc:
        raise _invalid(path, f"instance: malformed ({type(exc).__name__})") from None
    return Report(path, data, prop["id"], case, Accuracy(float(eps)))


def read_report(path: str | os.PathLike[str]) -> Report:
    """Read and validate a report (JSON only: nothing is unpickled or evaluated)."""
    p = Path(path)
    if p.is_dir():
        raise InvalidInput(f"{p}: is a directory, expected a report file")
    try:
        data = read_json(p)
    except RecursionError:
        raise InvalidInput(f"{p}: not valid JSON (nested too deeply)") from None
    return validate_report(data, p)


def list_reports(reports_dir: str | os.PathLike[str] = DEFAULT_DIR) -> list[Path]:
    """The JSON reports in ``<reports_dir>/failures``, sorted by name."""
    return sorted((Path(reports_dir) / FAILURES).glob("*.json"))
