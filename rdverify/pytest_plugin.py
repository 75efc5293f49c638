"""rdverify's pytest plugin (registered by the ``pytest11`` entry point, no conftest needed).

* registers the Hypothesis profiles and loads ``ci`` unless ``--hypothesis-profile``
  or ``RDVERIFY_PROFILE`` says otherwise;
* prints a terminal-summary table of every property run: examples, how many met
  the precondition (the vacuity guard), violations, inconclusive examples, branches;
* writes a failure report (``rdverify.reports``) for every shrunk failure of a
  property into ``--rdverify-reports DIR`` (default ``reports/`` under the rootdir)
  and lists the reports written in the terminal summary.
Options are prefixed ``--rdverify-``.
"""

from __future__ import annotations

import os
from pathlib import Path

from rdverify import profiles

_ROWS: list[dict] = []
_WRITTEN: list[Path] = []
_HOOKS: list = []


def pytest_addoption(parser) -> None:
    group = parser.getgroup("rdverify")
    group.addoption(
        "--rdverify-reports",
        action="store",
        default=None,
        help="directory for rdverify failure reports (default: reports/)",
    )


def pytest_configure(config) -> None:
    chosen = config.getoption("hypothesis_profile", default=None)
    if not chosen:
        profiles.load(os.environ.get(profiles.ENV_VAR, profiles.CI))
    from rdverify.reports import report_hook
    from rdverify.runner import FAILURE_HOOKS

    option = config.getoption("rdverify_reports", default=None)
    reports_dir = Path(option) if option else Path(config.rootpath) / "reports"
    hook = report_hook(reports_dir, "pytest", _WRITTEN.append)
    FAILURE_HOOKS.append(hook)
    _HOOKS.append(hook)


def pytest_unconfigure(config) -> None:
    from rdverify.runner import FAILURE_HOOKS

    for hook in _HOOKS:
        if hook in FAILURE_HOOKS:
            FAILURE_HOOKS.remove(hook)
    _HOOKS.clear()


def pytest_runtest_logreport(report) -> None:
    if report.when != "call":
        return
    for key, value in getattr(report, "user_properties", []):
        if key == "rdverify" and isinstance(value, dict):
            _ROWS.append({**value, "outcome": report.outcome})


def pytest_terminal_summary(terminalreporter) -> None:
    tr = terminalreporter
    if _WRITTEN:
        tr.section("rdverify failure reports")
        for path in dict.fromkeys(_WRITTEN):
            tr.write_line(f"{path}  (rdverify replay {path})")
    if not _ROWS:
        return
    tr.section(f"rdverify properties (profile {profiles.current()})")
    header = (f"{'property':38} {'kind':12} {'examples':>8} {'met':>5} {'viol':>5} {'inconcl':>7} "
              f"{'near-deg':>8} {'time':>7}")
    tr.write_line(header)
    for row in sorted(_ROWS, key=lambda r: r["property"]):
        tr.write_line(
            f"{row['property']:38} {row['kind']:12} {row['examples']:>8} {row['precondition_met']:>5} "
            f"{row['violations']:>5} {row['inconclusive']:>7} {row.get('near_degenerate', 0):>8} "
            f"{row['time_s']:>6.1f}s"
        )
        branches = row.get("branches") or {}
        if branches:
            tr.write_line("    branches: " + ", ".join(f"{k}: {v}" for k, v in sorted(branches.items())))
