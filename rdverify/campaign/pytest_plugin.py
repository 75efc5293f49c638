"""rdverify's pytest plugin (registered by the ``pytest11`` entry point, no conftest needed).

Loading it changes nothing for tests that are not rdverify's properties: it never loads a
Hypothesis profile (rdverify's runner builds its properties' settings from
:mod:`rdverify.suite.profiles` itself; importing that module only registers the names ``ci``,
``dev`` and ``hunt`` where no profile of that name exists, so that ``--hypothesis-profile`` can
name them), and it imports the rest of rdverify only when the first rdverify property runs.

* records ``--hypothesis-profile`` (when it names an rdverify profile) as the profile of
  rdverify's properties; ``RDVERIFY_PROFILE`` works too; the default is ``ci``; and records
  ``--hypothesis-seed``, which then seeds the derandomized ``ci`` runs too;
* prints a terminal-summary table of every property run: examples, how many met
  the precondition (the vacuity guard), violations, inconclusive examples, branches;
* writes a failure report (:mod:`rdverify.campaign.reports`) for every shrunk failure of a
  property into ``--rdverify-reports DIR`` (default ``reports/`` under the rootdir)
  and lists the reports written in the terminal summary;
* once a session has collected rdverify properties, a violation found by calling a property's
  test outside rdverify's runner (HypoFuzz fuzzing the collected tests) is written as an
  ordinary failure report (mode ``fuzz``) too: one per property, of the smallest
  counterexample seen, replacing the larger ones.
Options are prefixed ``--rdverify-``.  It lives in the campaign layer because it writes reports.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import pytest

from rdverify.suite import profiles

if TYPE_CHECKING:
    from rdverify.suite.runner import Failure, FailureHook

MARKER = "rdverify"
"""The marker of rdverify's property tests (set by :func:`rdverify.suite.runner.property_test`)."""

_ROWS: list[dict[str, Any]] = []
_WRITTEN: list[Path] = []
_HOOKS: list[FailureHook] = []
_STANDALONE: list[FailureHook] = []


def pytest_addoption(parser: pytest.Parser) -> None:
    """Add ``--rdverify-reports``."""
    group = parser.getgroup("rdverify")
    group.addoption(
        "--rdverify-reports",
        action="store",
        default=None,
        help="directory for rdverify failure reports (default: reports/)",
    )
    group.addoption("--rdverify-impl", default=None, metavar="SPEC",
                    help="check an external implementation (module:object, path.py:object, entry point)")
    group.addoption("--rdverify-impl-cmd", default=None, metavar="COMMAND",
                    help="check an external implementation speaking JSON lines on stdin/stdout")
    group.addoption("--rdverify-impl-xfails", default=None, metavar="FILE",
                    help="property ids the implementation is expected to fail")


def pytest_configure(config: pytest.Config) -> None:
    """Declare the marker and record the profile choice (nothing global, nothing imported)."""
    config.addinivalue_line("markers", f"{MARKER}: an rdverify property (statistics, failure reports)")
    chosen = config.getoption("hypothesis_profile", default=None)
    profiles.select(chosen if chosen in profiles.PROFILES else None)
    profiles.force_seed(config.getoption("hypothesis_seed", default=None))
    impl = config.getoption("rdverify_impl", default=None)
    command = config.getoption("rdverify_impl_cmd", default=None)
    xfails = config.getoption("rdverify_impl_xfails", default=None)
    if impl or command or xfails:  # only then is the rest of rdverify imported here
        from rdverify.core.errors import InvalidInput
        from rdverify.suite.subject import activate

        try:
            activate(impl, command, xfails)
        except InvalidInput as exc:
            raise pytest.UsageError(f"rdverify: {exc}") from None


def pytest_runtest_setup(item: pytest.Item) -> None:
    """Before the first rdverify property runs: register the failure-report hook."""
    if _HOOKS or item.get_closest_marker(MARKER) is None:
        return
    from rdverify.campaign.reports import report_hook
    from rdverify.suite.runner import FAILURE_HOOKS

    hook = report_hook(_reports_dir(item.config), "pytest", _WRITTEN.append)
    FAILURE_HOOKS.append(hook)
    _HOOKS.append(hook)


def pytest_unconfigure(config: pytest.Config) -> None:
    """Remove the hook again (pytest may configure several times in one process)."""
    profiles.select(None)
    profiles.force_seed(None)
    if config.getoption("rdverify_impl", default=None) or config.getoption("rdverify_impl_cmd", default=None):
        from rdverify.suite.subject import clear_subject

        clear_subject()
    if not _HOOKS:
        return
    from rdverify.suite.runner import FAILURE_HOOKS

    for hook in _HOOKS:
        if hook in FAILURE_HOOKS:
            FAILURE_HOOKS.remove(hook)
    _HOOKS.clear()


def _reports_dir(config: pytest.Config) -> Path:
    option = config.getoption("rdverify_reports", default=None)
    return Path(option) if option else Path(config.rootpath) / "reports"


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Once rdverify properties are collected: report violations found outside the runner."""
    if _STANDALONE or not any(item.get_closest_marker(MARKER) for item in items):
        return
    from rdverify.suite.runner import STANDALONE_HOOKS

    hook = _smallest_report_hook(_reports_dir(config))
    STANDALONE_HOOKS.append(hook)  # kept after the session: a fuzzer calls the tests afterwards
    _STANDALONE.append(hook)


def _smallest_report_hook(reports_dir: Path) -> FailureHook:
    """Write each property's smallest counterexample seen (S·A, then S) and remove larger ones."""
    from rdverify.campaign.reports import write_report

    best: dict[str, tuple[tuple[int, int], Path]] = {}

    def hook(failure: Failure) -> None:
        mdp = failure.case.mdp
        size = (mdp.n_states * mdp.n_actions, mdp.n_states)
        old = best.get(failure.prop.id)
        if old is not None and old[0] <= size:
            return
        path = write_report(failure, reports_dir, "fuzz", profiles.current())
        if old is not None and old[1] != path:
            for stale in (old[1], old[1].with_suffix(".md")):
                stale.unlink(missing_ok=True)
        best[failure.prop.id] = (size, path)

    return hook


@pytest.hookimpl(tryfirst=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo[None]) -> None:
    """Attach the statistics row an rdverify property test recorded to its report."""
    if call.when != "call" or item.get_closest_marker(MARKER) is None:
        return
    from rdverify.suite.runner import RECORDED

    while RECORDED:
        item.user_properties.append(("rdverify", RECORDED.pop(0)))


def pytest_runtest_logreport(report: pytest.TestReport) -> None:
    """Collect the statistics rows rdverify's property tests record."""
    if report.when != "call":
        return
    for key, value in getattr(report, "user_properties", []):
        if key == "rdverify" and isinstance(value, dict):
            _ROWS.append({**value, "outcome": report.outcome})


def pytest_terminal_summary(terminalreporter: pytest.TerminalReporter) -> None:
    """Print the reports written and the per-property statistics table."""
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
