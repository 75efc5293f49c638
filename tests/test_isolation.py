"""Installing rdverify changes nothing for other code in the same environment.

* the pytest plugin (loaded from the ``pytest11`` entry point in every pytest session of the
  environment) leaves another project's Hypothesis tests alone: default profile, randomized,
  default example database, no forced seed, its own profiles win — and it imports none of the
  heavy parts of rdverify;
* importing rdverify (its runner, pipelines, properties, plugin, CLI) leaves BLAS threads alone;
  only rdverify's own entry points limit them (the CLI for the process, the runner for a run).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

PLAIN_TEST = '''
import json
import os
import sys
from pathlib import Path

from hypothesis import given, settings, strategies as st

HEAVY = ("rdverify.pipelines", "rdverify.solvers", "rdverify.envs", "rdverify.suite.runner",
         "rdverify.suite.property", "rdverify.campaign.reports", "rdverify.campaign.verify",
         "rdverify.cli", "cvxpy", "piqp", "highspy", "clarabel")
OUT = Path(os.environ["ISOLATION_OUT"])
SEEN = []


def test_rdverify_plugin_is_loaded(request):
    plugin = request.config.pluginmanager.get_plugin("rdverify")
    assert plugin is not None, "the rdverify pytest11 plugin was not loaded"
    assert plugin.__name__ == "rdverify.campaign.pytest_plugin"
    assert any(line.startswith("rdverify:") for line in request.config.getini("markers"))


def test_no_heavy_imports():
    loaded = [name for name in HEAVY if name in sys.modules]
    assert not loaded, f"the rdverify plugin imported {loaded}"


def test_seed_not_forced(request):
    assert request.config.getoption("hypothesis_seed") is None


@given(st.integers())
def test_plain_hypothesis(x):
    assert settings.get_current_profile_name() == os.environ["EXPECT_PROFILE"]
    current = settings()
    assert current.derandomize is False
    assert current.database is not None
    assert current.max_examples == int(os.environ["EXPECT_MAX_EXAMPLES"])
    assert "rdverify.pipelines" not in sys.modules
    SEEN.append(x)
    OUT.write_text(json.dumps(SEEN))
'''

OWN_CI_PROFILE = '''
from hypothesis import settings

settings.register_profile("ci", max_examples=7)
'''


CI_VARIABLES = ("CI", "TF_BUILD", "BUILDKITE", "CIRCLECI", "CIRRUS_CI", "CODEBUILD_BUILD_ID",
                "GITHUB_ACTIONS", "GITLAB_CI", "HEROKU_TEST_RUN_ID", "TEAMCITY_VERSION", "bamboo.buildKey")
"""Variables from which Hypothesis itself infers a CI machine and loads its own ``ci`` profile."""


def _clean_env(**extra: str) -> dict[str, str]:
    """The environment without pytest/xdist/Hypothesis/rdverify variables of this session.

    The CI-detection variables go too: on a CI machine Hypothesis (not rdverify) makes ``ci`` the
    default profile, and these tests compare against Hypothesis's behaviour on a plain machine;
    ``test_ci_machine_keeps_hypothesis_ci_default`` covers the CI case.
    """
    env = {k: v for k, v in os.environ.items()
           if not k.startswith(("PYTEST_", "HYPOTHESIS", "RDVERIFY_", "_HYPOTHESIS"))
           and k not in CI_VARIABLES}
    env["PYTHONDONTWRITEBYTECODE"] = "1"
    env.update(extra)
    return env


def _project(root: Path, conftest: str | None = None) -> Path:
    root.mkdir()
    (root / "pytest.ini").write_text("[pytest]\n")  # its own rootdir: nothing of rdverify's config
    (root / "test_plain.py").write_text(PLAIN_TEST)
    if conftest is not None:
        (root / "conftest.py").write_text(conftest)
    return root


def _run_project(project: Path, out: Path, *args: str, profile: str = "default",
                 max_examples: int = 100) -> list[int]:
    env = _clean_env(ISOLATION_OUT=str(out), EXPECT_PROFILE=profile,
                     EXPECT_MAX_EXAMPLES=str(max_examples))
    res = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", *args,
                          str(project)], cwd=project, env=env, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stdout + res.stderr
    assert "4 passed" in res.stdout, res.stdout
    return json.loads(out.read_text())


def test_other_project_keeps_hypothesis_defaults(tmp_path: Path) -> None:
    """Default profile, randomized (runs differ), default database, plugin loaded but light."""
    project = _project(tmp_path / "other")
    runs = [_run_project(project, tmp_path / "run0.json"), _run_project(project, tmp_path / "run1.json")]
    for i in range(2, 5):  # two randomized runs of 100 integers agree with negligible probability
        if any(r != runs[0] for r in runs[1:]):
            break
        runs.append(_run_project(project, tmp_path / f"run{i}.json"))
    assert all(len(r) >= 50 for r in runs), [len(r) for r in runs]
    assert any(r != runs[0] for r in runs[1:]), "every run generated the same examples: derandomized"


def test_other_project_profile_named_like_rdverify_wins(tmp_path: Path) -> None:
    """A project's own ``ci`` profile is the one ``--hypothesis-profile ci`` loads, not rdverify's."""
    project = _project(tmp_path / "other", conftest=OWN_CI_PROFILE)
    seen = _run_project(project, tmp_path / "run.json", "--hypothesis-profile", "ci", profile="ci",
                        max_examples=7)
    assert 1 <= len(seen) <= 7


BLAS_PRELUDE = '''
import json
import sys

import numpy
import scipy.linalg
from threadpoolctl import threadpool_info, threadpool_limits


def blas():
    return {d["filepath"]: d["num_threads"] for d in threadpool_info() if d["user_api"] == "blas"}


if min(blas().values(), default=0) < 2:
    threadpool_limits(2, user_api="blas")  # a baseline that a limit to 1 visibly changes
baseline = blas()
report = {"baseline": baseline}
'''

BLAS_IMPORTS = '''
import rdverify
import rdverify.campaign.pytest_plugin
import rdverify.campaign.verify
import rdverify.cli
import rdverify.pipelines
import rdverify.suite.runner
from rdverify.suite.property import all_properties

all_properties()
report["after_import"] = blas()

from rdverify.core.blas import limit_blas_threads

limit_blas_threads()
report["after_limit"] = blas()
print(json.dumps(report))
'''

BLAS_RUNNER = '''
from hypothesis import strategies as st

from rdverify.core.blas import blas_threads
from rdverify.envs.paper import environment
from rdverify.suite.case import Case
from rdverify.suite.property import Property, holds
from rdverify.suite.runner import run_property

with blas_threads():
    report["inside_context"] = blas()
report["after_context"] = blas()

seen = []


def check(case, ctx):
    seen.append(blas())
    return holds(1.0, 0.0)


prop = Property(id="blas-probe", claim="c", label="l", statement="s", kind="claim",
                strategy=lambda: st.just(Case(environment("bandit"), epsilon=0.1)), check=check,
                pipelines="one")
stats = run_property(prop, max_examples=3)
report["examples"] = stats.examples
report["inside_run"] = seen
report["after_run"] = blas()
print(json.dumps(report))
'''


def _blas_report(code: str, **env: str) -> dict:
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300,
                         env=_clean_env(OPENBLAS_NUM_THREADS="2", **env))
    assert res.returncode == 0, res.stderr
    report = json.loads(res.stdout.strip().splitlines()[-1])
    if not report["baseline"] or min(report["baseline"].values()) < 2:
        pytest.skip(f"cannot set a BLAS baseline of 2 threads here: {report['baseline']}")
    return report


def test_importing_rdverify_leaves_blas_alone_and_the_cli_limit_applies() -> None:
    report = _blas_report(BLAS_PRELUDE + BLAS_IMPORTS)
    assert report["after_import"] == report["baseline"]
    assert report["after_limit"] == {lib: 1 for lib in report["baseline"]}


def test_runner_limits_blas_for_the_run_only() -> None:
    report = _blas_report(BLAS_PRELUDE + BLAS_RUNNER)
    one = {lib: 1 for lib in report["baseline"]}
    assert report["inside_context"] == one
    assert report["after_context"] == report["baseline"]
    assert report["examples"] >= 1 and report["inside_run"]
    assert all(seen == one for seen in report["inside_run"])
    assert report["after_run"] == report["baseline"]


def test_blas_threads_auto_leaves_blas_alone() -> None:
    code = BLAS_PRELUDE + '''
from rdverify.core.blas import blas_threads, limit_blas_threads

with blas_threads():
    report["inside_context"] = blas()
limit_blas_threads()
report["after_limit"] = blas()
print(json.dumps(report))
'''
    report = _blas_report(code, RDVERIFY_BLAS_THREADS="auto")
    assert report["inside_context"] == report["baseline"]
    assert report["after_limit"] == report["baseline"]


PROFILE_PROBE = '''
import json
import os
from pathlib import Path

from hypothesis import settings


def test_probe():
    current = settings()
    Path(os.environ["ISOLATION_OUT"]).write_text(json.dumps({
        "profile": settings.get_current_profile_name(), "derandomize": current.derandomize,
        "database": current.database is None, "max_examples": current.max_examples}))
'''


def test_ci_machine_keeps_hypothesis_ci_default(tmp_path: Path) -> None:
    """On a CI machine another project gets Hypothesis's own ``ci`` default, as without rdverify."""
    project = tmp_path / "other"
    project.mkdir()
    (project / "pytest.ini").write_text("[pytest]\n")
    (project / "test_probe.py").write_text(PROFILE_PROBE)
    seen = []
    for plugin in ([], ["-p", "no:rdverify"]):
        out = tmp_path / f"probe{len(seen)}.json"
        res = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", *plugin,
                              str(project)], cwd=project, env=_clean_env(ISOLATION_OUT=str(out), CI="true"),
                             capture_output=True, text=True, timeout=300)
        assert res.returncode == 0, res.stdout + res.stderr
        seen.append(json.loads(out.read_text()))
    assert seen[0] == seen[1]
    assert seen[0]["profile"] == "ci" and seen[0]["derandomize"] is True


def test_rdverify_profiles_ignore_a_ci_machine() -> None:
    """rdverify's ``dev`` and ``hunt`` stay randomized where Hypothesis detects CI (``CI`` set)."""
    code = ("from rdverify.suite import profiles as p; "
            "print(p.PROFILES['dev'].derandomize, p.PROFILES['hunt'].derandomize, "
            "p.PROFILES['ci'].derandomize, p.current())")
    res = subprocess.run([sys.executable, "-c", code], env=_clean_env(CI="true"), capture_output=True,
                         text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    assert res.stdout.split() == ["False", "False", "True", "ci"]
