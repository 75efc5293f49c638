"""CONTRIBUTING.md's recipes, each followed end to end.

* Adding a property: in a temporary copy of the repository (the git-tracked files), a new
  ``properties/prop_*.py`` written as the recipe says is listed by ``rdverify list``, passes under
  ``pytest``, ``rdverify verify`` and ``rdverify hunt``, and fails once the code it guards (the
  attack) is broken.  The repository itself is never touched.
* Adding a solver backend: backends registered at run time with ``register_backend`` solve a real
  attack and a real defense and are certified; wrong answers (a wrong dual sign, a perturbed
  primal, a failed status) raise ``SolverError``.
* Adding a pipeline: a pipeline built with ``build_attack`` / ``build_defense`` is registered,
  agrees with the default pipeline and is checked by every property.
* Adding an environment: a function added to ``ENVIRONMENTS`` runs through ``rdverify attack --env``.

Everything registered here is removed again (the registries are module-level).
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import re
import shutil
import subprocess
import sys
import textwrap
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from scipy.optimize import linprog

from rdverify.cli import main
from rdverify.core.errors import SolverError
from rdverify.core.mdp import MDP, resolve_target
from rdverify.core.neighbour import neighbours
from rdverify.core.tolerances import Accuracy
from rdverify.envs.paper import ENVIRONMENTS, PAPER_EPSILON, chain, environment, navigation
from rdverify.pipelines import (
    PIPELINES,
    Pipeline,
    checked_pipelines,
    register_pipeline,
    run_attack,
    run_defense,
)
from rdverify.pipelines.attack import attack, attack_problem
from rdverify.pipelines.defense import defend
from rdverify.solvers import (
    Backend,
    LinearProgram,
    QuadraticProgram,
    Solution,
    SolverStatus,
    raw_solve,
    register_backend,
    solve_qp,
)
from rdverify.solvers import registry as solver_registry
from rdverify.suite.case import Case
from rdverify.suite.property import PASS, get_property
from rdverify.suite.runner import evaluate, pipelines_for

ROOT = Path(__file__).resolve().parents[1]
AGREE = 1e-6
"""Two certified answers to the same problem agree to this (as in tests/test_pipelines.py)."""


# ====================================================================== adding a property

CONTRIBUTING = ROOT / "CONTRIBUTING.md"


def recipe_code(section: str) -> list[str]:
    """The fenced ``python`` blocks of CONTRIBUTING.md's ``## <section>``, dedented."""
    text = CONTRIBUTING.read_text(encoding="utf-8")
    body = text.split(f"\n## {section}\n", 1)[1].split("\n## ", 1)[0]
    blocks = re.findall(r"^( *)```python\n(.*?)^\1```", body, re.M | re.S)
    assert blocks, f"CONTRIBUTING.md, {section}: no python example"
    return [textwrap.dedent(code) for _, code in blocks]


PROPERTY_SOURCE = recipe_code("Adding a property")[0]
PROPERTY_ID = re.search(r'id="([^"]+)"', PROPERTY_SOURCE).group(1)  # type: ignore[union-attr]
PROPERTY_FILE = "properties/prop_contributing_example.py"

BREAK_THE_ATTACK = '''

# --- appended by tests/test_contributing.py: the attack returns R̄ unchanged ---
import dataclasses as _dataclasses  # noqa: E402

_original_build_attack = build_attack


def build_attack(*args, **kwargs):  # type: ignore[no-redef]
    att = _original_build_attack(*args, **kwargs)
    return _dataclasses.replace(att, poisoned=np.array(att.mdp.R, dtype=float))
'''

EDITABLE_FINDER = '''\
"""Make this interpreter see {root} as an editable install of rdverify would.

pyproject.toml installs strategies/ and properties/ as rdverify.strategies / rdverify.properties;
the editable install of the main checkout maps those names to *its* folders, so PYTHONPATH alone
would give the copy's rdverify with the main checkout's properties.
"""
import sys
from importlib.machinery import PathFinder

ROOT = {root!r}


class CopyFinder:
    @classmethod
    def find_spec(cls, fullname, path=None, target=None):
        if fullname in ("rdverify.strategies", "rdverify.properties"):
            return PathFinder.find_spec(fullname, [ROOT])
        return None


sys.meta_path.insert(0, CopyFinder)
'''


def copy_repository(dest: Path) -> Path:
    """The checkout's files as git sees them (tracked, and new ones not ignored), copied to ``dest``.

    In a clean checkout (CI) these are exactly the tracked files; while a change is being made,
    its new modules come along too.
    """
    try:
        out = subprocess.run(["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"],
                             cwd=ROOT, capture_output=True, check=True, timeout=60).stdout
    except (OSError, subprocess.SubprocessError):
        pytest.skip("not a git checkout")
    for name in out.decode().split("\0"):
        src = ROOT / name
        if name and src.is_file():  # a tracked file may be deleted in the working tree
            (dest / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dest / name)
    return dest


def installed_copy(base: Path, repo: Path) -> dict[str, Any]:
    """The environment that makes Python use ``repo`` as if it were installed editable."""
    site = base / f"site-{repo.name}"
    site.mkdir()
    (site / "sitecustomize.py").write_text(EDITABLE_FINDER.format(root=str(repo)), encoding="utf-8")
    env = {k: v for k, v in os.environ.items()
           if not k.startswith(("PYTEST_", "HYPOTHESIS_")) and k != "RDVERIFY_PROFILE"}
    env["PYTHONPATH"] = os.pathsep.join([str(site), str(repo)])
    return {"repo": repo, "env": env, "base": base}


@pytest.fixture(scope="module")
def checkout(tmp_path_factory) -> dict[str, Any]:
    """A copy of the repository, used as installed."""
    base = tmp_path_factory.mktemp("contributing")
    return installed_copy(base, copy_repository(base / "repo"))


def run_python(checkout: dict[str, Any], *args: str, timeout: float = 600) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, *args], cwd=checkout["repo"], env=checkout["env"],
                          capture_output=True, text=True, timeout=timeout)


def output(proc: subprocess.CompletedProcess) -> str:
    return f"exit {proc.returncode}\n--- stdout\n{proc.stdout[-6000:]}\n--- stderr\n{proc.stderr[-6000:]}"


@pytest.fixture(scope="module")
def with_property(checkout) -> dict[str, Any]:
    """The copy with the recipe's example property added."""
    (checkout["repo"] / PROPERTY_FILE).write_text(PROPERTY_SOURCE, encoding="utf-8")
    return checkout


def test_the_copy_is_what_python_imports(with_property):
    proc = run_python(with_property, "-c", "import rdverify, rdverify.strategies, rdverify.properties; "
                      "print(rdverify.__file__); print(rdverify.strategies.__file__); "
                      "print(rdverify.properties.__file__)")
    assert proc.returncode == 0, output(proc)
    repo = with_property["repo"].resolve()
    files = [Path(line).resolve() for line in proc.stdout.split()]
    assert files == [repo / "rdverify" / "__init__.py", repo / "strategies" / "__init__.py",
                     repo / "properties" / "__init__.py"]


def test_a_new_property_is_listed(with_property):
    proc = run_python(with_property, "-m", "rdverify.cli", "list", "--json")
    assert proc.returncode == 0, output(proc)
    rows = {row["id"]: row for row in json.loads(proc.stdout)}
    assert rows[PROPERTY_ID]["module"] == "rdverify.properties.prop_contributing_example"
    assert rows[PROPERTY_ID]["kind"] == "claim" and rows[PROPERTY_ID]["label"] == "lm.rakhsha"
    assert "lemma3-score-difference" in rows  # and the others are still there


def test_a_new_property_runs_under_pytest(with_property):
    proc = run_python(with_property, "-m", "pytest", "-q", "-p", "no:cacheprovider", PROPERTY_FILE)
    assert proc.returncode == 0, output(proc)
    assert "1 passed" in proc.stdout, output(proc)
    summary = [line.split() for line in proc.stdout.splitlines() if line.startswith(PROPERTY_ID)]
    assert summary and summary[0][1] == "claim" and int(summary[0][2]) > 0, output(proc)


def test_a_new_property_runs_under_verify_and_hunt(with_property):
    reports = with_property["base"] / "verify-reports"
    proc = run_python(with_property, "-m", "rdverify.cli", "verify", "--property", PROPERTY_ID,
                      "--time", "4", "--workers", "1", "--reports-dir", str(reports), "--json")
    assert proc.returncode == 0, output(proc)
    rows = json.loads(proc.stdout)["properties"]
    assert [r["property"] for r in rows] == [PROPERTY_ID]
    assert rows[0]["examples"] > 0 and rows[0]["violations"] == 0, rows

    hunted = with_property["base"] / "hunt"
    proc = run_python(with_property, "-m", "rdverify.cli", "hunt", "--property", PROPERTY_ID,
                      "--time", "3s", "--workers", "1", "--database", str(hunted / "db"),
                      "--reports-dir", str(hunted / "reports"), "--json")
    assert proc.returncode == 0, output(proc)
    rows = json.loads(proc.stdout)["properties"]
    assert [r["property"] for r in rows] == [PROPERTY_ID] and rows[0]["examples"] > 0, rows


def test_a_new_property_fails_when_the_code_it_guards_is_broken(with_property, tmp_path):
    """The recipe's last step: break the guarded code once and watch the property fail."""
    repo = tmp_path / "broken"
    shutil.copytree(with_property["repo"], repo)
    broken = installed_copy(tmp_path, repo)
    module = repo / "rdverify" / "pipelines" / "attack.py"
    module.write_text(module.read_text(encoding="utf-8") + BREAK_THE_ATTACK, encoding="utf-8")

    proc = run_python(broken, "-m", "pytest", "-q", "-p", "no:cacheprovider", PROPERTY_FILE)
    assert proc.returncode == 1, output(proc)
    assert f"{PROPERTY_ID} (Lemma 2, lm.rakhsha) violated" in proc.stdout, output(proc)
    reports = sorted((repo / "reports" / "failures").glob(f"{PROPERTY_ID}-*.json"))
    assert reports, "no failure report was written"


# ====================================================================== adding a solver backend

_STATUS = {0: SolverStatus.OPTIMAL, 1: SolverStatus.MAX_ITERATIONS, 2: SolverStatus.INFEASIBLE,
           3: SolverStatus.UNBOUNDED, 4: SolverStatus.NUMERICAL_ERROR}


def solve_lp_dual_simplex(problem: LinearProgram, accuracy: Accuracy, **options: Any) -> Solution:
    """A new LP backend: scipy's HiGHS dual simplex, in the common sign convention.

    HiGHS's marginals are ∂objective/∂(right-hand side); with L = cᵀx + yᵀ(A_eq x − b_eq) +
    zᵀ(Gx − h) − wᵀx the multipliers are their negatives (z ≥ 0 for Gx ≤ h).
    """
    has_ineq = problem.G is not None and problem.G.shape[0] > 0
    t0 = time.perf_counter()
    res = linprog(problem.c, A_ub=problem.G if has_ineq else None, b_ub=problem.h if has_ineq else None,
                  A_eq=problem.A_eq, b_eq=problem.b_eq, bounds=(0, None), method="highs-ds",
                  options={"primal_feasibility_tolerance": max(accuracy.eps, 1e-10),
                           "dual_feasibility_tolerance": max(accuracy.eps, 1e-10)})
    ok = res.status == 0
    return Solution(
        backend="contributing-dual-simplex",
        status=_STATUS.get(int(res.status), SolverStatus.UNKNOWN),
        success=bool(ok),
        x=np.asarray(res.x, dtype=float) if ok else None,
        z=(-np.asarray(res.ineqlin.marginals, dtype=float) if has_ineq else np.zeros(0)) if ok else None,
        y=-np.asarray(res.eqlin.marginals, dtype=float) if ok else None,
        objective=float(res.fun) if ok else math.nan,
        solve_time=time.perf_counter() - t0,
        info={"native_status": f"{res.status}: {res.message}", "interior_point": False},
    )


def solve_qp_wrapped_piqp(problem: QuadraticProgram, accuracy: Accuracy, **options: Any) -> Solution:
    """A new QP backend that wraps an existing one (piqp, an interior-point method: polished)."""
    sol = raw_solve("qp", "piqp", problem, accuracy, **options)
    return dataclasses.replace(sol, backend="contributing-piqp", info={**sol.info, "interior_point": True})


def solve_lp_wrong_dual_sign(problem: LinearProgram, accuracy: Accuracy, **options: Any) -> Solution:
    """Broken: HiGHS's marginals passed on as they are (the wrong sign convention)."""
    sol = solve_lp_dual_simplex(problem, accuracy)
    assert sol.y is not None and sol.z is not None
    return dataclasses.replace(sol, backend="contributing-broken", y=-sol.y, z=-sol.z)


def solve_lp_perturbed(problem: LinearProgram, accuracy: Accuracy, **options: Any) -> Solution:
    """Broken: claims optimality for a point that is off by 1e-4."""
    sol = solve_lp_dual_simplex(problem, accuracy)
    assert sol.x is not None
    return dataclasses.replace(sol, backend="contributing-broken", x=sol.x + 1e-4)


def solve_lp_failed(problem: LinearProgram, accuracy: Accuracy, **options: Any) -> Solution:
    """A backend that gives up: its failure must reach the caller as a SolverError."""
    return Solution(backend="contributing-broken", status=SolverStatus.MAX_ITERATIONS, success=False,
                    x=None, z=None, info={"native_status": "iteration limit (native)"})


def solve_qp_perturbed(problem: QuadraticProgram, accuracy: Accuracy, **options: Any) -> Solution:
    """Broken: piqp's answer, moved by 1e-3 and presented as an exact (non-interior) point."""
    sol = raw_solve("qp", "piqp", problem, accuracy)
    assert sol.x is not None
    return dataclasses.replace(sol, backend="contributing-broken", x=sol.x + 1e-3,
                               info={**sol.info, "interior_point": False})


@pytest.fixture
def backends() -> Iterator[Any]:
    """``register(kind, name, function)`` via the public API; the entries are removed afterwards."""
    added: list[Backend] = []

    def register(kind: str, name: str, function: str) -> Backend:
        entry = register_backend(Backend(name, kind, __name__, function, "scipy",  # type: ignore[arg-type]
                                         f"tests/test_contributing.py: {function}"))
        added.append(entry)
        return entry

    try:
        yield register
    finally:
        for entry in added:
            solver_registry.BACKENDS.remove(entry)


def poisoned_navigation() -> MDP:
    return attack(navigation(), PAPER_EPSILON["navigation"]).poisoned_mdp


def test_a_registered_lp_backend_solves_a_certified_defense(backends):
    backends("lp", "contributing-dual-simplex", "solve_lp_dual_simplex")
    assert "contributing-dual-simplex" in solver_registry.names("lp")
    assert "contributing-dual-simplex" in solver_registry.available("lp")
    poisoned = poisoned_navigation()
    for mode in ({}, {"epsilon_known": PAPER_EPSILON["navigation"]}, {"epsilon_defense": 0.2}):
        ours = defend(poisoned, backend="contributing-dual-simplex", **mode)
        default = defend(poisoned, **mode)
        assert ours.backend == "contributing-dual-simplex" and ours.status == "optimal"
        assert ours.residuals, "the answer was not certified"
        assert abs(ours.objective - default.objective) <= AGREE


def test_a_registered_qp_backend_solves_a_certified_attack(backends):
    backends("qp", "contributing-piqp", "solve_qp_wrapped_piqp")
    for mdp, eps in ((navigation(), 0.1), (chain(6), 0.1), (environment("bandit"), 1.0)):
        ours = attack(mdp, eps, backend="contributing-piqp")
        default = attack(mdp, eps, backend="cvxpy")
        assert ours.backend.startswith("contributing-piqp") and ours.status == "optimal"
        assert ours.residuals, "the answer was not certified"
        assert float(np.max(np.abs(ours.poisoned - default.poisoned))) <= AGREE


@pytest.mark.parametrize("function", ["solve_lp_wrong_dual_sign", "solve_lp_perturbed", "solve_lp_failed"])
def test_a_wrong_lp_answer_raises_solver_error(backends, function):
    backends("lp", "contributing-broken", function)
    poisoned = poisoned_navigation()
    with pytest.raises(SolverError) as info:
        defend(poisoned, backend="contributing-broken")
    assert "contributing-broken" in str(info.value)
    if function == "solve_lp_failed":
        assert "iteration limit (native)" in str(info.value)


def test_a_wrong_qp_answer_raises_solver_error(backends):
    backends("qp", "contributing-broken", "solve_qp_perturbed")
    with pytest.raises(SolverError, match="contributing-broken"):
        attack(navigation(), 0.1, backend="contributing-broken")
    with pytest.raises(SolverError):  # solve_qp directly: the same certification path
        mdp = chain(4)
        tgt = resolve_target(mdp, None)
        solve_qp(attack_problem(mdp, neighbours(mdp, tgt), 0.1), "contributing-broken")


def test_backend_names_are_unique_per_kind(backends):
    with pytest.raises(ValueError, match="already registered"):
        register_backend(Backend("scipy", "lp", __name__, "solve_lp_dual_simplex", "scipy", "a duplicate"))
    backends("qp", "contributing-two-kinds", "solve_qp_wrapped_piqp")  # one name, two kinds
    backends("lp", "contributing-two-kinds", "solve_lp_dual_simplex")
    assert "contributing-two-kinds" in solver_registry.names("qp")
    assert "contributing-two-kinds" in solver_registry.names("lp")


# ====================================================================== adding a pipeline

PIPELINE = "contributing-cvxpy+highspy"


def recipe_pipeline() -> tuple[Any, Any]:
    """``my_attack`` and ``my_defense`` exactly as CONTRIBUTING.md writes them."""
    namespace: dict[str, Any] = {}
    exec(compile(recipe_code("Adding a pipeline")[0], str(CONTRIBUTING), "exec"), namespace)
    return namespace["my_attack"], namespace["my_defense"]


@pytest.fixture
def pipeline() -> Iterator[Pipeline]:
    attack_fn, defense_fn = recipe_pipeline()
    entry = register_pipeline(Pipeline(PIPELINE, "cvxpy", "highspy", "CONTRIBUTING.md's example",
                                       attack_fn=attack_fn, defense_fn=defense_fn))
    try:
        yield entry
    finally:
        PIPELINES.pop(PIPELINE, None)


def test_a_registered_pipeline_is_checked(pipeline):
    """Every property runs on it: an attack claim and a defense claim pass through it."""
    assert PIPELINES[PIPELINE] is pipeline
    assert checked_pipelines()[-1] == PIPELINE
    for prop_id, case in (("lemma7-kkt", Case(mdp=chain(5), epsilon=0.1)),
                          ("thm6-underestimate", Case(mdp=navigation(), epsilon=0.1, epsilon_defense=0.05))):
        prop = get_property(prop_id)
        assert PIPELINE in pipelines_for(prop, case, all_pipelines=True)
        (outcome,) = evaluate(prop, case, pipelines=[PIPELINE])
        assert outcome.pipeline == PIPELINE and outcome.verdict == PASS, outcome


def test_a_registered_pipeline_agrees_with_the_default(pipeline):
    for mdp, eps in ((navigation(), 0.1), (chain(6), 0.1)):
        ours, default = run_attack(PIPELINE, mdp, eps), run_attack("piqp+scipy", mdp, eps)
        assert ours.backend.startswith("mine-") and ours.residuals
        assert float(np.max(np.abs(ours.poisoned - default.poisoned))) <= AGREE
        for mode in ({}, {"epsilon_known": eps}, {"epsilon_defense": 2 * eps}):
            d_ours = run_defense(PIPELINE, ours.poisoned_mdp, **mode)
            d_default = run_defense("piqp+scipy", default.poisoned_mdp, **mode)
            assert d_ours.backend.startswith("mine-") and d_ours.residuals
            assert d_ours.mode == d_default.mode
            assert abs(d_ours.objective - d_default.objective) <= AGREE


def test_register_pipeline_rejects_duplicates_and_missing_functions(pipeline):
    with pytest.raises(ValueError, match="already registered"):
        register_pipeline(dataclasses.replace(pipeline))
    with pytest.raises(ValueError, match="attack_fn"):
        register_pipeline(Pipeline("contributing-incomplete", "cvxpy", "highspy"))
    assert "contributing-incomplete" not in PIPELINES


def test_the_pipeline_is_gone_afterwards():
    assert PIPELINE not in PIPELINES and PIPELINE not in checked_pipelines()
    assert not any(b.name.startswith("contributing-") for b in solver_registry.BACKENDS)


# ====================================================================== adding an environment


def two_rooms() -> MDP:
    """A new environment: two rooms, stay (0) or move (1) w.p. 0.9; π† stays in the worse room."""
    P = np.empty((2, 2, 2))
    for s in range(2):
        P[s, 0] = [0.9, 0.1] if s == 0 else [0.1, 0.9]  # stay
        P[s, 1] = P[s, 0][::-1]  # move
    R = np.array([[0.0, 0.0], [1.0, 1.0]])
    return MDP(P, R, np.array([1.0, 0.0]), 0.9, target=np.array([0, 1]), name="two-rooms")


def test_a_new_environment_runs_through_rdverify_attack(monkeypatch, capsys):
    monkeypatch.setitem(ENVIRONMENTS, "two-rooms", two_rooms)
    assert environment("two-rooms").name == "two-rooms"
    assert main(["attack", "--env", "two-rooms", "--epsilon", "0.1", "--json"]) == 0
    out, err = capsys.readouterr()
    assert err == ""
    data = json.loads(out)
    assert data["target"] == [0, 1] and data["status"] == "optimal"
    expected = attack(two_rooms(), 0.1)
    np.testing.assert_allclose(np.asarray(data["poisoned_rewards"]), expected.poisoned, atol=AGREE)
    assert data["distance"] > 0  # π† (stay in the worse room) was not optimal under R̄

    assert main(["attack", "--env", "two-rooms", "--epsilon", "0.1"]) == 0
    assert "attack on two-rooms" in capsys.readouterr().out


def test_the_environment_is_gone_afterwards():
    assert "two-rooms" not in ENVIRONMENTS
