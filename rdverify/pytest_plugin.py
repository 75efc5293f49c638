"""rdverify's pytest plugin (registered by the ``pytest11`` entry point).

Options are prefixed ``--rdverify-``.  Failure reports and the regression
corpus hook in here (see rdverify.reports).
"""

from __future__ import annotations


def pytest_addoption(parser) -> None:
    group = parser.getgroup("rdverify")
    group.addoption(
        "--rdverify-reports",
        action="store",
        default=None,
        help="directory for rdverify failure reports (default: reports/)",
    )
