"""The CI regression check: replay every file of reports/regressions/ against its property.

Canary (and conjecture) regressions must still be refuted; claim and
differential regressions must hold on every checked pipeline.
"""

from __future__ import annotations

import pytest

from rdverify.campaign.regressions import check_regression, load_regression, regression_files

FILES = regression_files()


@pytest.mark.parametrize("path", FILES, ids=[p.stem for p in FILES])
def test_regression(path) -> None:
    ok, message = check_regression(load_regression(path))
    assert ok, message
