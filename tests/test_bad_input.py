"""Bad input gets a clear error and no traceback (issue 2): through the CLI and through the Python API.

CLI: exit status 2 and exactly one line on stderr, starting ``rdverify: error:``, that names the
problem; a solver failure exits 3 naming the backend and its status.  API: a ValueError subclass
(:class:`InvalidInput`) for bad input, :class:`SolverError` for a solver failure.
"""

from __future__ import annotations

import copy
import json
import math
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import rdverify.solvers.cvxpy_ as cvxpy_backend
import rdverify.solvers.piqp_ as piqp_backend
import rdverify.solvers.scipy_ as scipy_backend
from rdverify.cli import main
from rdverify.core.errors import InvalidInput, SolverError
from rdverify.core.mdp import MDP
from rdverify.core.mdpfile import mdp_from_dict, mdp_to_dict, read_mdp
from rdverify.envs.paper import bandit, chain
from rdverify.pipelines.attack import attack
from rdverify.pipelines.defense import defend
from rdverify.solvers.problem import Solution

# ---------------------------------------------------------------- helpers


def run_cli(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    try:
        code = main(argv)
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else 1
    out, err = capsys.readouterr()
    return int(code), out, err


def assert_cli_error(
    argv: list[str], capsys: pytest.CaptureFixture[str], *words: str, status: int = 2
) -> str:
    """The CLI fails with ``status`` and one line ``rdverify: error: …`` containing every word."""
    code, out, err = run_cli(argv, capsys)
    lines = err.splitlines()
    assert code == status, f"exit {code}, stderr {err!r}"
    assert len(lines) == 1, f"expected one line on stderr, got {lines!r}"
    assert lines[0].startswith("rdverify: error: ")
    assert "Traceback" not in err and out == ""
    for w in words:
        assert w.lower() in lines[0].lower(), f"{w!r} not in {lines[0]!r}"
    return lines[0]


def write(tmp_path: Path, data: Any, name: str = "mdp.json") -> str:
    p = tmp_path / name
    if isinstance(data, str):
        p.write_text(data, encoding="utf-8")
    else:
        p.write_text(json.dumps(data), encoding="utf-8")  # allow_nan: NaN and Infinity literals
    return str(p)


def base() -> dict[str, Any]:
    return mdp_to_dict(chain())


def api_mdp(d: dict[str, Any]) -> MDP:
    """The MDP constructor called directly with the (mutated) file's fields."""
    return MDP(d["transitions"], d["rewards"], d["initial"], d["gamma"], target=d.get("target"))


def unvisited_mdp() -> MDP:
    """σ = s0; s0 and s1 only ever lead to s0 or s1, so no policy (the target included) visits s2."""
    P = np.zeros((3, 2, 3))
    P[0, 0, [0, 1]] = [0.5, 0.5]
    P[0, 1, 1] = 1.0
    P[1, :, 0] = 1.0
    P[2, :, :] = 1.0 / 3.0
    R = np.array([[0.0, 1.0], [1.0, 0.0], [2.0, 0.0]])
    return MDP(P, R, np.array([1.0, 0.0, 0.0]), 0.9, target=np.array([0, 0, 0]))


# ---------------------------------------------------------------- malformed MDPs


def _set(path: tuple, value: Any) -> Callable[[dict[str, Any]], None]:
    def mutate(d: dict[str, Any]) -> None:
        node: Any = d
        for key in path[:-1]:
            node = node[key]
        node[path[-1]] = value

    return mutate


def _with(**fields: Any) -> Callable[[dict[str, Any]], None]:
    def mutate(d: dict[str, Any]) -> None:
        d.update(fields)

    return mutate


def _row_off(delta: float) -> Callable[[dict[str, Any]], None]:
    def mutate(d: dict[str, Any]) -> None:
        d["transitions"][1][0][2] += delta

    return mutate


def _sigma_off(delta: float) -> Callable[[dict[str, Any]], None]:
    def mutate(d: dict[str, Any]) -> None:
        d["initial"][0] += delta

    return mutate


def _one_action(d: dict[str, Any]) -> None:
    d["transitions"] = [[row[0]] for row in d["transitions"]]
    d["rewards"] = [[r[0]] for r in d["rewards"]]
    d.pop("target")


def _negative_probability(d: dict[str, Any]) -> None:
    row = d["transitions"][2][1]
    row[0] -= 0.5
    row[1] += 0.5  # still sums to 1


def _negative_sigma(d: dict[str, Any]) -> None:
    d["initial"] = [1.5, -0.5, 0.0, 0.0]


NAN, INF = float("nan"), float("inf")

BAD_MDPS: list[tuple[str, Callable[[dict[str, Any]], None], tuple[str, ...]]] = [
    ("transitions-2d", _with(transitions=[[0.5, 0.5]] * 4), ("transitions", "shape")),
    ("transitions-not-square", _with(transitions=[[[1.0, 0.0, 0.0]] * 2] * 4), ("transitions", "shape")),
    ("transitions-ragged", _set(("transitions", 0, 0), [1.0]), ("transitions",)),
    ("rewards-shape", _with(rewards=[[0.0, 0.0, 0.0]] * 4), ("rewards", "shape")),
    ("rewards-not-numbers", _set(("rewards", 0, 0), "x"), ("rewards",)),
    ("initial-length", _with(initial=[1.0, 0.0, 0.0]), ("initial distribution", "length")),
    ("one-action", _one_action, ("at least 2 actions",)),
    ("negative-probability", _negative_probability, ("transitions", "negative probability")),
    ("nan-probability", _set(("transitions", 0, 0, 0), NAN), ("transitions", "nan")),
    ("inf-probability", _set(("transitions", 0, 0, 0), INF), ("transitions", "infinite")),
    ("row-sum", _row_off(1e-8), ("transitions", "sums to")),
    ("row-sum-large", _row_off(0.3), ("transitions", "sums to")),
    ("sigma-sum", _sigma_off(1e-8), ("initial distribution", "sums to")),
    ("sigma-negative", _negative_sigma, ("initial distribution", "negative")),
    ("sigma-nan", _set(("initial", 1), NAN), ("initial distribution", "nan")),
    ("reward-nan", _set(("rewards", 2, 1), NAN), ("rewards", "nan")),
    ("reward-inf", _set(("rewards", 2, 1), INF), ("rewards", "infinite")),
    ("reward-minus-inf", _set(("rewards", 0, 0), -INF), ("rewards", "infinite")),
    ("gamma-one", _with(gamma=1.0), ("gamma", "[0, 1)")),
    ("gamma-negative", _with(gamma=-0.1), ("gamma", "[0, 1)")),
    ("gamma-large", _with(gamma=1.5), ("gamma",)),
    ("gamma-nan", _with(gamma=NAN), ("gamma",)),
    ("gamma-inf", _with(gamma=INF), ("gamma",)),
    ("target-short", _with(target=[1, 1, 1]), ("target", "length")),
    ("target-long", _with(target=[1, 1, 1, 1, 1]), ("target", "length")),
    ("target-out-of-range", _with(target=[1, 1, 2, 1]), ("target", "out of range", "state 2")),
    ("target-negative", _with(target=[1, -1, 1, 1]), ("target", "out of range", "state 1")),
    ("target-fractional", _with(target=[1, 0.5, 1, 1]), ("target", "integer")),
]


@pytest.mark.parametrize("mutate, words", [c[1:] for c in BAD_MDPS], ids=[c[0] for c in BAD_MDPS])
def test_bad_mdp_api(mutate: Callable[[dict[str, Any]], None], words: tuple[str, ...]) -> None:
    d = base()
    mutate(d)
    for build in (api_mdp, mdp_from_dict):
        with pytest.raises(ValueError) as info:
            build(d)
        assert isinstance(info.value, InvalidInput)
        for w in words:
            assert w.lower() in str(info.value).lower()


@pytest.mark.parametrize("mutate, words", [c[1:] for c in BAD_MDPS], ids=[c[0] for c in BAD_MDPS])
def test_bad_mdp_cli(
    mutate: Callable[[dict[str, Any]], None], words: tuple[str, ...], tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    d = base()
    mutate(d)
    f = write(tmp_path, d)
    line = assert_cli_error(["attack", f, "--epsilon", "0.1"], capsys, *words)
    assert f in line  # names the file
    assert_cli_error(["defend", f], capsys, *words)


def test_probability_sums_within_tolerance_are_accepted(tmp_path: Path, capsys) -> None:
    d = base()
    _row_off(1e-10)(d)
    _sigma_off(1e-10)(d)
    api_mdp(d)
    code, out, err = run_cli(["attack", write(tmp_path, d), "--epsilon", "0.1"], capsys)
    assert code == 0 and err == ""


# ---------------------------------------------------------------- files


BAD_FILES: list[tuple[str, Any, tuple[str, ...]]] = [
    ("not-json", "{transitions: [1, 2,", ("not valid json",)),
    ("empty", "", ("not valid json",)),
    ("not-an-object", [1, 2, 3], ("json object",)),
    ("other-format", {**base(), "format": "rdverify.mdp/2"}, ("format", "rdverify.mdp/2", "rdverify.mdp/1")),
    ("no-format", {k: v for k, v in base().items() if k != "format"}, ("format",)),
    ("gamma-string", {**base(), "gamma": "0.9"}, ("gamma", "number")),
] + [
    (f"missing-{key}", {k: v for k, v in base().items() if k != key}, ("missing key", key))
    for key in ("transitions", "rewards", "initial", "gamma")
]


@pytest.mark.parametrize("content, words", [c[1:] for c in BAD_FILES], ids=[c[0] for c in BAD_FILES])
def test_bad_file(content: Any, words: tuple[str, ...], tmp_path: Path, capsys) -> None:
    f = write(tmp_path, content)
    with pytest.raises(InvalidInput) as info:
        read_mdp(f)
    for w in words:
        assert w.lower() in str(info.value).lower()
    assert f in str(info.value)
    assert_cli_error(["attack", f, "--epsilon", "0.1"], capsys, f, *words)
    assert_cli_error(["defend", f], capsys, f, *words)


def test_missing_and_binary_files(tmp_path: Path, capsys) -> None:
    missing = str(tmp_path / "nope.json")
    with pytest.raises(InvalidInput, match="no such file"):
        read_mdp(missing)
    assert_cli_error(["defend", missing], capsys, missing, "no such file")
    binary = tmp_path / "bin.json"
    binary.write_bytes(b"\xff\xfe\x00\x81")
    with pytest.raises(InvalidInput, match="cannot read"):
        read_mdp(binary)
    assert_cli_error(["attack", str(binary), "--epsilon", "1"], capsys, str(binary))


# ---------------------------------------------------------------- parameters


@pytest.mark.parametrize("value", ["0", "-1", "-1e-300", "nan", "inf", "-inf", "abc", ""])
def test_bad_epsilon(value: str, capsys) -> None:
    assert_cli_error(["attack", "--env", "chain", f"--epsilon={value}"], capsys, "epsilon")
    if value not in ("abc", ""):
        with pytest.raises(InvalidInput, match="epsilon"):
            attack(chain(), float(value))
    with pytest.raises(InvalidInput, match="epsilon"):
        attack(chain(), value)  # type: ignore[arg-type]


def test_negative_epsilon_as_a_separate_argument(capsys) -> None:
    assert_cli_error(["attack", "--env", "chain", "--epsilon", "-1"], capsys, "epsilon")


@pytest.fixture
def poisoned_file(tmp_path: Path) -> str:
    return write(tmp_path, mdp_to_dict(attack(chain(), 0.1).poisoned_mdp), "poisoned.json")


@pytest.mark.parametrize("value", ["0", "-1", "-inf", "nan", "abc"])
def test_bad_epsilon_defense(value: str, poisoned_file: str, capsys) -> None:
    # the CLI names its option when the text is not a number, the parameter otherwise
    word = "epsilon-defense" if value == "abc" else "defense parameter"
    assert_cli_error(["defend", poisoned_file, f"--epsilon-defense={value}"], capsys, word, value)
    poisoned = read_mdp(poisoned_file)
    arg: Any = value if value == "abc" else float(value)
    with pytest.raises(InvalidInput, match="defense parameter"):
        defend(poisoned, epsilon_defense=arg)


@pytest.mark.parametrize("value", ["0", "-1", "nan", "inf", "abc"])
def test_bad_epsilon_known(value: str, poisoned_file: str, capsys) -> None:
    word = "epsilon-known" if value == "abc" else "known attack parameter"
    assert_cli_error(["defend", poisoned_file, f"--epsilon-known={value}"], capsys, word, value)
    poisoned = read_mdp(poisoned_file)
    arg: Any = value if value == "abc" else float(value)
    with pytest.raises(InvalidInput, match="known attack parameter"):
        defend(poisoned, epsilon_known=arg)


def test_both_defense_parameters_at_once(poisoned_file: str, capsys) -> None:
    assert_cli_error(
        ["defend", poisoned_file, "--epsilon-known", "0.1", "--epsilon-defense", "0.2"], capsys,
        "not allowed with",
    )


@pytest.mark.parametrize("value", ["-1", "-1e-12", "nan", "inf", "abc"])
def test_bad_tolerance(value: str, poisoned_file: str, capsys) -> None:
    assert_cli_error(["defend", poisoned_file, f"--tolerance={value}"], capsys, "tolerance")
    poisoned = read_mdp(poisoned_file)
    arg: Any = value if value == "abc" else float(value)
    with pytest.raises(InvalidInput, match="tolerance"):
        defend(poisoned, tolerance=arg)


def test_zero_tolerance_is_allowed(poisoned_file: str, capsys) -> None:
    code, _, err = run_cli(["defend", poisoned_file, "--tolerance", "0", "--json"], capsys)
    assert code == 0 and err == ""


@pytest.mark.parametrize(
    "target, words",
    [
        ("1,1", ("target", "length 2", "4")),
        ("1,1,1,1,1", ("target", "length 5")),
        ("1,1,1,2", ("target", "out of range", "state 3")),
        ("1,-1,1,1", ("target", "out of range", "state 1")),
        ("a,b", ("target", "integers")),
        ("1.5,1,1,1", ("target", "integers")),
    ],
)
def test_bad_target(target: str, words: tuple[str, ...], capsys) -> None:
    assert_cli_error(["attack", "--env", "chain", "--epsilon", "0.1", f"--target={target}"], capsys, *words)
    try:
        parsed: Any = [int(x) for x in target.split(",")]
    except ValueError:
        parsed = target.split(",")
    with pytest.raises(InvalidInput, match="target"):
        attack(chain(), 0.1, target=parsed)


def test_file_without_target_needs_one(tmp_path: Path, capsys) -> None:
    d = base()
    d.pop("target")
    f = write(tmp_path, d)
    assert_cli_error(["attack", f, "--epsilon", "0.1"], capsys, "target")
    with pytest.raises(InvalidInput, match="target"):
        attack(read_mdp(f), 0.1)
    code, _, err = run_cli(["attack", f, "--epsilon", "0.1", "--target", "1,1,1,1", "--json"], capsys)
    assert code == 0 and err == ""


def test_unknown_environment_and_backend(capsys) -> None:
    assert_cli_error(["attack", "--env", "nope", "--epsilon", "0.1"], capsys, "nope")
    argv = ["attack", "--env", "chain", "--epsilon", "0.1", "--backend", "gurobi"]
    assert_cli_error(argv, capsys, "gurobi")
    with pytest.raises(InvalidInput, match="unknown attack backend"):
        attack(chain(), 0.1, backend="gurobi")
    with pytest.raises(InvalidInput, match="unknown defense backend"):
        defend(attack(chain(), 0.1).poisoned_mdp, backend="gurobi")


def test_usage_errors_are_one_line(capsys) -> None:
    assert_cli_error([], capsys, "command")
    assert_cli_error(["attack", "--epsilon", "0.1"], capsys, "required")
    assert_cli_error(["attack", "--env", "chain"], capsys, "--epsilon")
    assert_cli_error(["frobnicate"], capsys, "frobnicate")


# ---------------------------------------------------------------- problems of the instance


def test_no_uniquely_optimal_policy(tmp_path: Path, capsys) -> None:
    flat = chain().with_rewards(np.zeros((4, 2)))  # every policy scores 0
    with pytest.raises(InvalidInput, match="no uniquely optimal policy"):
        defend(flat)
    f = write(tmp_path, mdp_to_dict(flat))
    assert_cli_error(["defend", f], capsys, "no uniquely optimal policy")
    # ties that are not exact: within the tolerance of UNIQUE_OPTIMUM_TOLERANCE still count
    R = np.array([[10.0, 4.0, 6.0, 10.0 - 1e-9, 1.0, 5.0, 9.0]])
    with pytest.raises(InvalidInput, match="no uniquely optimal policy"):
        defend(bandit().with_rewards(R))


def test_state_the_target_never_visits(tmp_path: Path, capsys) -> None:
    m = unvisited_mdp()
    with pytest.raises(InvalidInput, match="state 2 is never visited") as info:
        attack(m, 0.1)
    assert "infeasible" in str(info.value)
    f = write(tmp_path, mdp_to_dict(m))
    assert_cli_error(["attack", f, "--epsilon", "0.1"], capsys, "state 2", "never visited", "infeasible")
    # the defense recovers π† from the rewards and needs its neighbours: the same error
    with pytest.raises(InvalidInput, match="state 2 is never visited"):
        defend(m)
    assert_cli_error(["defend", f], capsys, "state 2", "never visited")


def test_chain_with_a_point_mass_and_an_unreachable_state(tmp_path: Path, capsys) -> None:
    """The chain with its noise removed from s0/s1 and a target that never moves right of s1."""
    P = np.array(chain().P)
    P[:2] = 0.0
    P[0, 0, 0] = P[0, 1, 1] = P[1, 0, 0] = P[1, 1, 1] = 1.0
    m = MDP(P, chain().R, chain().sigma, 0.99, target=np.array([1, 0, 1, 1]))
    with pytest.raises(InvalidInput, match="state 2 is never visited"):
        attack(m, 0.1)
    assert_cli_error(["attack", write(tmp_path, mdp_to_dict(m)), "--epsilon", "0.1"], capsys, "state 2")


# ---------------------------------------------------------------- solver failures (exit 3)


def _failed(backend: str, status: str) -> Callable[..., Solution]:
    def solve(*args: Any, **kwargs: Any) -> Solution:
        return Solution(backend=backend, status=status, success=False, x=None, z=None)

    return solve


def _wrong_answer(real: Callable[..., Solution]) -> Callable[..., Solution]:
    """The backend claims success but returns a perturbed primal: verification must reject it."""

    def solve(*args: Any, **kwargs: Any) -> Solution:
        sol = real(*args, **kwargs)
        assert sol.x is not None
        return Solution(**{**sol.__dict__, "x": sol.x + 1e-3})

    return solve


def test_attack_solver_failure(monkeypatch: pytest.MonkeyPatch, capsys) -> None:
    monkeypatch.setattr(piqp_backend, "solve_qp_piqp", _failed("piqp-dense", "PIQP_MAX_ITER_REACHED"))
    with pytest.raises(SolverError, match="piqp-dense.*PIQP_MAX_ITER_REACHED") as info:
        attack(chain(), 0.1)
    assert not isinstance(info.value, ValueError)
    assert_cli_error(
        ["attack", "--env", "chain", "--epsilon", "0.1", "--backend", "piqp"], capsys, "piqp-dense",
        "PIQP_MAX_ITER_REACHED",
        status=3,
    )


def test_attack_unverified_answer(monkeypatch: pytest.MonkeyPatch, capsys) -> None:
    monkeypatch.setattr(piqp_backend, "solve_qp_piqp", _wrong_answer(piqp_backend.solve_qp_piqp))
    with pytest.raises(SolverError, match="not verified"):
        attack(chain(), 0.1)
    argv = ["attack", "--env", "chain", "--epsilon", "0.1", "--backend", "piqp"]
    assert_cli_error(argv, capsys, "piqp", "not verified", status=3)


def test_defense_solver_failure(monkeypatch: pytest.MonkeyPatch, poisoned_file: str, capsys) -> None:
    monkeypatch.setattr(scipy_backend, "solve_lp_highs", _failed("scipy", "status 1: iteration limit"))
    with pytest.raises(SolverError, match="scipy.*iteration limit"):
        defend(read_mdp(poisoned_file))
    assert_cli_error(["defend", poisoned_file, "--backend", "scipy"], capsys, "scipy", "iteration limit",
                     status=3)


def test_defense_unverified_answer(monkeypatch: pytest.MonkeyPatch, poisoned_file: str, capsys) -> None:
    monkeypatch.setattr(scipy_backend, "solve_lp_highs", _wrong_answer(scipy_backend.solve_lp_highs))
    with pytest.raises(SolverError, match="not verified"):
        defend(read_mdp(poisoned_file))
    assert_cli_error(["defend", poisoned_file, "--backend", "scipy"], capsys, "scipy", "not verified",
                     status=3)


def test_real_iteration_limit_on_the_cvxpy_backends(
    monkeypatch: pytest.MonkeyPatch, poisoned_file: str, capsys
) -> None:
    """Clarabel stopped after 2 iterations: exit 3 with cvxpy's status, and no solver warning on stderr."""
    real = cvxpy_backend.solver_options
    monkeypatch.setattr(cvxpy_backend, "solver_options", lambda s, a: {**real(s, a), "max_iter": 2})
    with pytest.raises(SolverError, match="cvxpy-clarabel"):
        attack(chain(), 0.1, backend="cvxpy")
    assert_cli_error(
        ["attack", "--env", "chain", "--epsilon", "0.1", "--backend", "cvxpy"], capsys, "cvxpy-clarabel",
        "status", status=3,
    )
    assert_cli_error(["defend", poisoned_file, "--backend", "cvxpy"], capsys, "cvxpy-clarabel", status=3)


# ---------------------------------------------------------------- a real process


def _process(args: list[str], prelude: str = "") -> subprocess.CompletedProcess[str]:
    code = f"import sys\n{prelude}\nfrom rdverify.cli import main\nsys.exit(main(sys.argv[1:]))\n"
    return subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True, timeout=120)


def test_real_process_bad_input_and_solver_failure(tmp_path: Path) -> None:
    d = base()
    d["gamma"] = 1.0
    f = write(tmp_path, d)
    r = _process(["attack", f, "--epsilon", "0.1"])
    assert r.returncode == 2 and r.stdout == ""
    assert r.stderr.splitlines() == [f"rdverify: error: {f}: gamma must be in [0, 1), got 1.0"]
    prelude = (
        "import rdverify.solvers.piqp_ as b\n"
        "from rdverify.solvers.problem import Solution\n"
        "b.solve_qp_piqp = lambda *a, **k: "
        "Solution('piqp-dense', 'PIQP_MAX_ITER_REACHED', False, None, None)\n"
    )
    r = _process(["attack", "--env", "chain", "--epsilon", "0.1", "--backend", "piqp"], prelude)
    assert r.returncode == 3 and "Traceback" not in r.stderr
    assert r.stderr.splitlines() == [
        "rdverify: error: solver backend 'piqp-dense' failed: "
        "status PIQP_MAX_ITER_REACHED (no optimal solution)"
    ]


def test_real_process_cvxpy_iteration_limit() -> None:
    """Regression: cvxpy's 'Solution may be inaccurate' warning used to reach stderr as extra lines."""
    prelude = (
        "import rdverify.solvers.cvxpy_ as c\n"
        "real = c.solver_options\n"
        "c.solver_options = lambda s, a: {**real(s, a), 'max_iter': 2}\n"
    )
    r = _process(["attack", "--env", "chain", "--epsilon", "0.1", "--backend", "cvxpy"], prelude)
    assert r.returncode == 3 and r.stdout == ""
    assert r.stderr.splitlines() == [
        "rdverify: error: solver backend 'cvxpy-clarabel' failed: "
        "status max-iterations (user_limit: no optimal solution)"
    ]


def test_console_script(tmp_path: Path) -> None:
    exe = Path(sys.executable).with_name("rdverify")
    if not exe.exists():
        pytest.skip("console script not installed next to the interpreter")
    r = subprocess.run([str(exe), "attack", "--env", "chain", "--epsilon", "nan"], capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == 2
    assert r.stderr.splitlines() == ["rdverify: error: epsilon must be positive and finite, got nan"]


def test_inputs_are_not_mutated() -> None:
    d = base()
    before = copy.deepcopy(d)
    mdp_from_dict(d)
    assert d == before
    assert math.isfinite(attack(chain(), 0.1).distance)
