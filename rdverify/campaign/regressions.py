"""The regression corpus: promoted counterexamples that every ``pytest`` run replays.

``rdverify promote REPORT`` copies a report's instance into
``reports/regressions/<property-id>-<hash>.json`` (format
``rdverify.regression/1``; committed to the repository).  ``tests/test_regressions.py``
replays every file against its property on every checked pipeline at the suite's
default accuracy:

* canary and conjecture regressions must still be refuted (a violation on at
  least one pipeline) — the search machinery still sees a known counterexample;
* claim and differential regressions must now hold on every pipeline (no
  violation and no inconclusive solve) — the bug they recorded stays fixed.

The property's *current* kind decides which; reading is JSON only.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rdverify.campaign.reports import read_report, safe_name, write_text_atomic
from rdverify.core.errors import InvalidInput
from rdverify.core.io import jsonable, read_json
from rdverify.core.tolerances import DEFAULT, Accuracy
from rdverify.suite.case import Case, case_from_dict
from rdverify.suite.property import Kind, Outcome, Property, Verdict, get_property
from rdverify.suite.runner import evaluate, pipelines_for

REGRESSION_FORMAT = "rdverify.regression/1"
REFUTED_KINDS = (Kind.CANARY, Kind.CONJECTURE)


def default_dir() -> Path:
    """``reports/regressions`` of the source checkout holding this package, else of the cwd."""
    root = Path(__file__).resolve().parent.parent
    if (root / "pyproject.toml").is_file():
        return root / "reports" / "regressions"
    return Path("reports") / "regressions"


@dataclass(frozen=True)
class Regression:
    """A regression file read back: its property, its instance and the raw JSON."""

    path: Path
    property_id: str
    case: Case
    data: dict[str, Any]


def promote(report_path: str | os.PathLike[str],
            regressions_dir: str | os.PathLike[str] | None = None) -> Path:
    """Copy a report's instance into the corpus; the same report always lands in the same file."""
    report = read_report(report_path)
    get_property(report.property_id)  # unknown property: InvalidInput now, not at the next pytest
    data = report.data
    outcomes = {str(o.get("pipeline", "")): o.get("margin") for o in data["outcomes"]}
    entry = {
        "format": REGRESSION_FORMAT,
        "property": data["property"],
        "expect": "refuted" if report.kind in REFUTED_KINDS else "holds",
        "instance": data["instance"],
        "source": {
            "report": report.path.name,
            "hash": data.get("hash", ""),
            "solver_eps": report.accuracy.eps,
            "violating_pipelines": report.violating_pipelines,
            "margins": outcomes,
            "found_by": data.get("found_by", {}),
            "versions": data.get("versions", {}),
        },
    }
    digest = str(data.get("hash") or report.case.digest()[:12])
    name = f"{safe_name(report.property_id)}-{safe_name(digest)}.json"
    out = Path(regressions_dir or default_dir()) / name
    write_text_atomic(out, json.dumps(jsonable(entry), indent=1) + "\n")
    return out


def regression_files(regressions_dir: str | os.PathLike[str] | None = None) -> list[Path]:
    """The corpus files (``*.json``), sorted; the repository's corpus by default."""
    return sorted(Path(regressions_dir or default_dir()).glob("*.json"))


def load_regression(path: str | os.PathLike[str]) -> Regression:
    """Read and validate one regression file (JSON only; InvalidInput naming the file)."""
    p = Path(path)
    data = read_json(p)
    if not isinstance(data, dict) or data.get("format") != REGRESSION_FORMAT:
        raise InvalidInput(f"{p}: not a regression file (format {REGRESSION_FORMAT!r} expected)")
    prop = data.get("property")
    if not isinstance(prop, dict) or not isinstance(prop.get("id"), str):
        raise InvalidInput(f"{p}: 'property' must be an object with a string 'id'")
    try:
        case = case_from_dict(data.get("instance"))
    except InvalidInput as exc:
        raise InvalidInput(f"{p}: instance: {exc}") from None
    except (TypeError, ValueError, OverflowError) as exc:
        raise InvalidInput(f"{p}: instance: malformed ({type(exc).__name__})") from None
    return Regression(p, prop["id"], case, data)


def judge_regression(prop: Property, outcomes: list[Outcome]) -> tuple[bool, str]:
    """Canary/conjecture: still refuted; claim/differential: holds on every pipeline."""
    bad = [o.pipeline for o in outcomes if o.verdict == Verdict.VIOLATION]
    inconclusive = [o.pipeline for o in outcomes if o.verdict == Verdict.INCONCLUSIVE]
    if prop.kind in REFUTED_KINDS:
        if bad:
            return True, f"still refuted on {', '.join(bad)}"
        return False, f"{prop.kind} {prop.id} is no longer refuted by this regression instance"
    if bad:
        detail = "; ".join(f"{o.pipeline}: margin {o.margin:.6g} {o.message}".strip()
                           for o in outcomes if o.verdict == Verdict.VIOLATION)
        return False, f"{prop.kind} {prop.id} still violated on {', '.join(bad)} ({detail})"
    if inconclusive:
        return False, f"{prop.id}: inconclusive (solver failure) on {', '.join(inconclusive)}"
    return True, "holds on every pipeline"


def check_regression(reg: Regression, accuracy: Accuracy = DEFAULT,
                     prop: Property | None = None) -> tuple[bool, str]:
    """Replay one regression file against its property on every checked pipeline."""
    prop = prop or get_property(reg.property_id)
    outcomes = evaluate(prop, reg.case, accuracy, pipelines_for(prop, reg.case, all_pipelines=True))
    ok, message = judge_regression(prop, outcomes)
    return ok, f"{reg.path.name}: {message}"
