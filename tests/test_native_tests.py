"""Every property is a real, module-level Hypothesis test, and Hypothesis's tooling sees it.

* one ``@given`` test per property, named after its id, collected with the ``hypothesis`` and
  ``rdverify`` markers; rdverify's runner runs that very function;
* ``--hypothesis-show-statistics`` prints each property's events and ``target`` score;
* observability records name the property; ``--hypothesis-seed`` seeds the derandomized runs;
  ``@reproduce_failure`` on a property's test replays the failure;
* a violation found by calling the test outside rdverify's runner (HypoFuzz) is reported, once
  per property, with the smallest counterexample; HypoFuzz collects every property except the
  canaries (skipped where HypoFuzz is not installed: it is not a dependency).
"""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from hypothesis import is_hypothesis_test, reproduce_failure
from hypothesis import strategies as st

from rdverify.campaign.pytest_plugin import _smallest_report_hook
from rdverify.campaign.reports import read_report
from rdverify.envs.paper import environment
from rdverify.suite import profiles, runner
from rdverify.suite.case import Case
from rdverify.suite.compat import reproduce_request, standard_database_key
from rdverify.suite.property import Kind, Property, all_properties, get_property, holds
from rdverify.suite.runner import PropertyFailed, run_property

ROOT = Path(__file__).resolve().parents[1]
CANARY = "canary-target-certifies"


def _module_test(prop: Property):  # noqa: ANN202 (a pytest test function)
    return getattr(sys.modules[prop.module], "test_" + prop.id.replace("-", "_"))


def _pytest(*args: str, cwd: Path = ROOT, **env: str) -> subprocess.CompletedProcess[str]:
    clean = {k: v for k, v in os.environ.items() if not k.startswith(("PYTEST_", "RDVERIFY_"))}
    return subprocess.run([sys.executable, "-m", "pytest", "-p", "no:cacheprovider", *args], cwd=cwd,
                          env={**clean, **env}, capture_output=True, text=True, timeout=600)


def test_every_property_is_a_module_level_hypothesis_test() -> None:
    props = all_properties()
    assert len(props) >= 38
    for pid, prop in props.items():
        test = _module_test(prop)
        assert is_hypothesis_test(test), pid
        assert {m.name for m in test.pytestmark} >= {"rdverify"}, pid
        inner = test.hypothesis.inner_test
        assert inner.__module__ == prop.module and inner.__name__ == test.__name__, pid
        # what rdverify's runs execute: this function (or the same file's first import)
        run_inner = runner._inner_test(prop)
        assert run_inner.__name__ == inner.__name__, pid
        assert runner.database_key(prop) == standard_database_key(inner), pid


def test_pytest_collects_one_hypothesis_test_per_property() -> None:
    res = _pytest("--collect-only", "-q", "-m", "hypothesis", "properties/")
    assert res.returncode == 0, res.stdout + res.stderr
    ids = [line for line in res.stdout.splitlines() if "::" in line]
    assert len(ids) == len(all_properties()), res.stdout
    names = {line.split("::")[1] for line in ids}
    assert names == {"test_" + p.replace("-", "_") for p in all_properties()}


def test_show_statistics_prints_the_property_events_and_target() -> None:
    res = _pytest("-q", "properties/prop_lemma07_kkt.py", "--hypothesis-show-statistics")
    assert res.returncode == 0, res.stdout + res.stderr
    stats = res.stdout.split("Hypothesis Statistics", 1)[1]
    assert "prop_lemma07_kkt.py::test_lemma7_kkt" in stats
    assert "attack active" in stats  # an event of the property
    assert "label='negative slack'" in stats  # its target score
    assert "settings.max_examples=60" in stats  # run under rdverify's ci profile


def test_observability_records_name_the_property(tmp_path: Path) -> None:
    res = _pytest("-q", str(ROOT / "properties" / "prop_lemma07_kkt.py"), cwd=tmp_path,
                  HYPOTHESIS_EXPERIMENTAL_OBSERVABILITY="1")
    assert res.returncode == 0, res.stdout + res.stderr
    files = list((tmp_path / ".hypothesis" / "observed").glob("*testcases.jsonl"))
    assert files, sorted(str(p) for p in tmp_path.rglob("*"))
    records = [json.loads(line) for f in files for line in f.read_text().splitlines()]
    cases = [r for r in records if r["type"] == "test_case"]
    assert len(cases) >= 60
    assert {r["property"] for r in cases} == {"properties/prop_lemma07_kkt.py::test_lemma7_kkt"}


BANDIT = environment("bandit")


def _recording_property(pid: str, seen: list[float]) -> Property:
    def check(case: Case, ctx: object) -> object:
        seen.append(case.epsilon)
        return holds(1.0, 0.0)

    cases = st.integers(1, 10**6).map(lambda k: Case(BANDIT, epsilon=k / 10**7))
    return Property(id=pid, claim="Test claim", label="test.label", statement="always true",
                    kind=Kind.CLAIM, strategy=lambda: cases, check=check, pipelines="one",
                    module=__name__)


def test_hypothesis_seed_seeds_the_derandomized_runs() -> None:
    """Hypothesis ignores --hypothesis-seed for a derandomized test; rdverify's ci runs use it."""
    streams: dict[object, list[list[float]]] = {}
    try:
        for seed in (None, 1, 1, 2):
            profiles.force_seed(seed)
            seen: list[float] = []
            run_property(_recording_property("native-seed", seen), max_examples=10)
            streams.setdefault(seed, []).append(seen)
    finally:
        profiles.force_seed(None)
    assert streams[1][0] == streams[1][1]  # the same seed, the same examples
    assert streams[1][0] != streams[2][0] and streams[1][0] != streams[None][0]


def test_reproduce_failure_on_the_property_test_replays_it(monkeypatch: pytest.MonkeyPatch) -> None:
    prop = get_property(CANARY)
    first = run_property(prop).failure
    assert first is not None and first.blob is not None
    version, blob = eval(first.blob.removeprefix("@reproduce_failure"))  # noqa: S307 (our own blob)
    marker = reproduce_failure(version, blob)(lambda: None)
    value = reproduce_request(marker)
    assert value == (version, blob)  # what the public decorator records
    # the user decorates the property's test (its module attribute) with @reproduce_failure
    monkeypatch.setattr(_module_test(prop), "_hypothesis_internal_use_reproduce_failure", value,
                        raising=False)
    again = run_property(prop).failure
    assert again is not None and again.case.digest() == first.case.digest()
    assert again.blob is None or again.blob == first.blob


def test_a_violation_outside_the_runner_is_reported_once_smallest(tmp_path: Path,
                                                                  monkeypatch: pytest.MonkeyPatch) -> None:
    """What HypoFuzz does: call the property's test on failing examples, ever smaller ones."""
    prop = get_property(CANARY)
    failure = run_property(prop).failure
    assert failure is not None
    seen: list[runner.Failure] = []
    monkeypatch.setattr(runner, "STANDALONE_HOOKS", [seen.append])
    monkeypatch.setattr(runner, "_STANDALONE", {})
    with pytest.raises(PropertyFailed):
        _module_test(prop).hypothesis.inner_test(failure.case)
    assert len(seen) == 1 and seen[0].case.digest() == failure.case.digest()

    hook = _smallest_report_hook(tmp_path)
    small = seen[0]
    big = runner.Failure(prop, Case(environment("gridworld"), epsilon=small.case.epsilon),
                         small.outcomes)
    hook(big)
    assert len(list((tmp_path / "failures").glob("*.json"))) == 1
    hook(small)
    hook(big)  # larger than the smallest seen: not written
    files = list((tmp_path / "failures").glob("*.json"))
    assert len(files) == 1 and len(list((tmp_path / "failures").glob("*.md"))) == 1
    assert json.loads(files[0].read_text())["found_by"]["mode"] == "fuzz"
    assert read_report(files[0]).case.mdp.n_states == small.case.mdp.n_states


@pytest.mark.skipif(importlib.util.find_spec("hypofuzz") is None,
                    reason="HypoFuzz is not installed (optional, non-commercial licence)")
def test_hypofuzz_collects_the_properties_but_not_the_canaries() -> None:
    code = ("from hypofuzz.collection import collect_tests\n"
            "r = collect_tests(['properties/', '-p', 'no:cacheprovider', '--hypothesis-profile', 'fuzz'])\n"
            "import json\n"
            "print(json.dumps({'fuzzed': [t.nodeid for t in r.fuzz_targets],\n"
            "                  'skipped': {k: str(v) for k, v in r.not_collected.items()}}))\n")
    res = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True,
                         timeout=600)
    assert res.returncode == 0, res.stdout + res.stderr
    out = json.loads(res.stdout.strip().splitlines()[-1])
    fuzzed = {n.split("::")[1] for n in out["fuzzed"]}
    props = all_properties().values()
    assert fuzzed == {"test_" + p.id.replace("-", "_") for p in props if p.kind != Kind.CANARY}
    skipped = {n.split("::")[1]: why for n, why in out["skipped"].items()}
    for p in props:
        if p.kind == Kind.CANARY:
            assert "sets_derandomize" in skipped["test_" + p.id.replace("-", "_")]


SEEDED_PROPERTY = '''
import os
from pathlib import Path

from hypothesis import given, strategies as st
from rdverify.envs.paper import environment
from rdverify.suite.case import Case
from rdverify.suite.property import Kind, Property, holds
from rdverify.suite.runner import check_example, property_test

CASES = st.integers(1, 10**6).map(lambda k: Case(environment("bandit"), epsilon=k / 10**7))


def check(case, ctx):
    with Path(os.environ["SEEN"]).open("a") as f:
        f.write(f"{case.epsilon!r}\\n")
    return holds(1.0, 0.0)


PROP = Property(id="tmp-seeded", claim="c", label="l", statement="true", kind=Kind.CLAIM,
                strategy=lambda: CASES, check=check, pipelines="one", module=__name__)


@property_test(PROP)
@given(PROP.strategy())
def test_tmp_seeded(case):
    check_example(PROP, case)
'''


def test_pytest_hypothesis_seed_option_reaches_the_ci_runs(tmp_path: Path) -> None:
    (tmp_path / "test_tmp_seeded.py").write_text(SEEDED_PROPERTY)
    streams = []
    for i, seed in enumerate(("1", "1", "2", None)):
        seen = tmp_path / f"seen{i}.txt"
        args = ["-q", "test_tmp_seeded.py"] + (["--hypothesis-seed", seed] if seed else [])
        res = _pytest(*args, cwd=tmp_path, SEEN=str(seen))
        assert res.returncode == 0, res.stdout + res.stderr
        streams.append(seen.read_text().split())
    assert len(streams[0]) >= 10
    assert streams[0] == streams[1] and streams[0] != streams[2] and streams[0] != streams[3]
