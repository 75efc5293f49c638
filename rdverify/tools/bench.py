"""``rdverify bench``: wall time and peak memory of each pipeline, beside the paper's Table 1.

Each (size, pipeline) row runs in its own forked child process, the rows of a size side by
side with their runs interleaved (:func:`run_rows`): one warm-up attack + defense each, then
``repeat`` timed rounds; the row reports the medians, the child's peak resident memory
(which includes the interpreter and imported libraries; see docs/benchmarks.md) and the ratio of
attack + defense to the ``cvxpy+cvxpy`` pipeline measured in the same run.  A child whose run
exceeds the per-run limit is killed and the row is skipped with a note; a size whose
predicted time (from the previous size, growing like S^3.3, S^1.5 for ``sparse``) exceeds
the limit four times over is skipped without running.

``throughput`` measures the property pipeline itself: random small instances (S ≤ 8,
A ≤ 4) per second through attack, defense and the bound quantities (ζ, β^μ, μ_min), after
importing every backend and WARMUP_INSTANCES untimed instances, pipelines interleaved in blocks;
``repeat`` timed runs (default THROUGHPUT_REPEAT) on the same instances, the medians reported.
Every timed run starts without the kept Φ of :func:`rdverify.core.neighbour.neighbours`.
"""

from __future__ import annotations

import math
import multiprocessing as mp
import resource
import statistics
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from rdverify.core.errors import InvalidInput, RdverifyError

if TYPE_CHECKING:
    from multiprocessing.connection import Connection

    from rdverify.core.mdp import MDP
    from rdverify.core.sparse import SparseMDP

Progress = Callable[[str], None]
"""Where progress lines go (the CLI writes them to stderr)."""

DEFAULT_SIZES = (4, 10, 20, 50, 100)
DEFAULT_PIPELINES = ("piqp+scipy", "cvxpy+cvxpy", "active-set", "sparse", "reference")
DEFAULT_REPEAT = 3
"""Default timed runs per (size, pipeline) row of :func:`run_bench` (the row reports medians)."""
BASELINE = "cvxpy+cvxpy"
GROWTH_EXPONENT = 3.3  # the measured growth of the straightforward implementation
GROWTH_BY_PIPELINE = {"sparse": 1.5, "active-set": 3.0}
HOPELESS = 4.0  # skip without running only if the prediction exceeds the limit this many times
DENSE_MAX_STATES = 2000  # dense pipelines need S·A·S floats for P alone

# ------------------------------------------------------------------------- the fastest pipeline

FAST_DENSE = "active-set"
"""The fastest pipeline on dense transitions (docs/benchmarks.md; `rdverify bench`)."""
FAST_SPARSE = "sparse"
"""The fastest pipeline on sparse transitions from SPARSE_MIN_STATES states on."""
SPARSE_MIN_STATES = 150
"""Below this the dense fast path wins even on sparse transitions (sparse-grid, measured with
``rdverify bench --env sparse-grid --sizes 100,196``: active-set 0.031 s vs sparse 0.072 s at
100 states, 0.146 s vs 0.111 s at 196)."""
SPARSE_MAX_DENSITY = 0.05
"""Transitions with at most this fraction of non-zero entries count as sparse (sparse-grid has
≤ 5 per row; the chain's noise makes every entry non-zero, and there ``sparse`` is ~70 times
slower than ``active-set`` at 1000 states)."""


def fastest_pipeline(mdp: Any) -> str:
    """``--pipeline auto`` for an instance: ``sparse`` for a SparseMDP or for large sparse
    transitions, ``active-set`` otherwise (whatever the size: a dense P is already S·A·S floats,
    and the sparse formulation of dense transitions is slower still)."""
    from rdverify.core.mdp import MDP

    if not isinstance(mdp, MDP):
        return FAST_SPARSE
    if mdp.n_states >= SPARSE_MIN_STATES and np.count_nonzero(mdp.P) <= SPARSE_MAX_DENSITY * mdp.P.size:
        return FAST_SPARSE
    return FAST_DENSE


def fastest_for_env(env: str) -> str:
    """``rdverify bench --pipeline auto``: ``sparse`` for sparse-grid, ``active-set`` otherwise."""
    return FAST_SPARSE if env == "sparse-grid" else FAST_DENSE


@dataclass
class Row:
    """One benchmark row: medians of the timed runs of one pipeline at one size."""

    env: str
    n_states: int
    n_actions: int
    pipeline: str
    attack_s: float
    defense_s: float
    peak_mb: float
    ratio_to_cvxpy: float | None = None
    attack_backend: str = ""
    defense_backend: str = ""

    @property
    def total_s(self) -> float:
        """Attack plus defense seconds."""
        return self.attack_s + self.defense_s


def bench_instance(env: str, size: int, pipeline: str) -> tuple[MDP | SparseMDP, float]:
    """(MDP, ε) for one row.  Dense pipelines get a dense MDP; ``sparse`` a SparseMDP for sparse-grid."""
    from rdverify.envs.paper import ENVIRONMENTS, PAPER_EPSILON, chain

    if env == "chain":
        return chain(size), PAPER_EPSILON["chain"]
    if env == "sparse-grid":
        from rdverify.envs.sparse_grid import default_epsilon, grid_side, sparse_grid

        m = sparse_grid(size)
        eps = default_epsilon(grid_side(size) ** 2)
        if pipeline == "sparse":
            return m, eps
        if m.n_states > DENSE_MAX_STATES:
            raise InvalidInput(f"dense pipeline at {m.n_states} states")
        return m.to_dense(), eps
    if env in ENVIRONMENTS:
        return ENVIRONMENTS[env](), PAPER_EPSILON.get(env, 0.1)
    names = ", ".join(ENVIRONMENTS)
    raise InvalidInput(f"unknown environment '{env}' (choose from chain, sparse-grid, {names})")


def clear_caches() -> None:
    """Forget the neighbours kept by the dense and the sparse core (Φ, the sparse neighbour
    scalars and structures, the last CSR conversion), so that a timed run computes its own."""
    from rdverify.core import neighbour, sparse

    neighbour.clear_cache()
    sparse.clear_cache()


def timed_run(pipeline: str, mdp: MDP | SparseMDP, eps: float) -> tuple[float, float, str, str]:
    """One attack + defense of a bench row: (attack s, defense s, their backends).  The run
    computes its own Φ (the defense may reuse its attack's), never a previous run's."""
    from rdverify.pipelines import run_attack, run_defense

    clear_caches()
    t0 = time.perf_counter()
    att = run_attack(pipeline, mdp, eps)
    t1 = time.perf_counter()
    dfn = run_defense(pipeline, att.poisoned_mdp)
    t2 = time.perf_counter()
    return t1 - t0, t2 - t1, att.backend, dfn.backend


class _RowChild:
    """One (size, pipeline) row's forked child, kept alive across the size's rounds: it builds its
    instance once, then answers each ``run`` with one attack + defense (its own Φ each time) and
    ``stop`` with its peak resident memory."""

    def __init__(self, env: str, size: int, pipeline: str, cpu: int | None) -> None:
        self.pipeline = pipeline
        ctx = mp.get_context("fork")
        self.conn, child = ctx.Pipe()
        self.proc = ctx.Process(target=_child, args=(child, env, size, pipeline, cpu), daemon=True)
        self.proc.start()
        child.close()

    def ask(self, command: str, time_limit: float) -> tuple[str, Any]:
        """('ok', answer) | ('error', message) | ('timeout', message) for ``run``, ``warm run``
        (an untimed run first, then a timed one) or ``stop``; the child is stopped on anything
        but 'ok'."""
        try:
            try:
                self.conn.send(command)
            except OSError:
                pass  # the child is gone: what it sent before (an error) is still to be read
            if not self.conn.poll(time_limit * (2 if command == "warm run" else 1)):
                self.close()
                return "timeout", f"exceeded the per-run limit ({time_limit:g} s)"
            status, payload = self.conn.recv()
        except (EOFError, OSError):
            status, payload = "error", "the benchmark process died (out of memory?)"
        if status != "ok":
            self.close()
        return status, payload

    def close(self) -> None:
        """Stop the child (it may already have exited)."""
        if self.proc.is_alive():
            self.proc.kill()
        self.proc.join(10)
        self.conn.close()


def _child(conn: Connection, env: str, size: int, pipeline: str, cpu: int | None) -> None:
    import os

    from rdverify.core.blas import limit_blas_threads

    limit_blas_threads()
    if cpu is not None:
        os.sched_setaffinity(0, {cpu})
    devnull = os.open(os.devnull, os.O_WRONLY)  # solver banners must not reach --json output
    os.dup2(devnull, 1)
    try:
        mdp, eps = bench_instance(env, size, pipeline)
        while (command := conn.recv()) != "stop":
            if command == "warm run":
                timed_run(pipeline, mdp, eps)  # untimed
            conn.send(("ok", timed_run(pipeline, mdp, eps)))
        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
        conn.send(("ok", {"n_states": mdp.n_states, "n_actions": mdp.n_actions, "peak_mb": peak}))
    except RdverifyError as exc:
        conn.send(("error", f"{type(exc).__name__}: {exc}"))
    except Exception as exc:  # pragma: no cover - reported as a note, never hidden
        conn.send(("error", f"{type(exc).__name__}: {exc}"))
    finally:
        conn.close()


WARM_RUN_S = 1.0
"""A row whose runs take less than this runs once untimed before each timed run (caches and
code paths warm again after the other rows' runs, as in a run of its own)."""


def run_rows(env: str, size: int, pipelines: Sequence[str], repeat: int, time_limit: float
             ) -> dict[str, tuple[str, dict[str, Any] | str]]:
    """Per pipeline, ('ok', row fields) | ('error', message) | ('timeout', message) at one size.

    Every pipeline's row runs in its own forked child, all of them at once: one warm-up round,
    then ``repeat`` timed rounds, each asking every child for one attack + defense in turn (the
    order rotating from round to round).  The rows' timed runs are interleaved, so that a change
    in the machine's speed while the size runs affects every row alike — on a shared machine it
    can change twofold within seconds (measured in docs/benchmarks.md), and a fast row timed in
    one go lands within one such spell.  The children share one CPU (the last this process may
    use), so that none is moved between CPUs mid-run and none runs beside another.  A row whose
    runs are short (WARM_RUN_S) warms up again before each timed run.  A row reports the medians
    of its timed runs.
    """
    import os

    cpu = max(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None  # Linux
    children = {p: _RowChild(env, size, p, cpu) for p in pipelines}
    times: dict[str, list[tuple[float, float, str, str]]] = {p: [] for p in pipelines}
    out: dict[str, tuple[str, dict[str, Any] | str]] = {}
    try:
        for k in range(repeat + 1):  # round 0 is the warm-up
            live = [p for p in pipelines if p not in out]
            turn = k % len(live) if live else 0
            for p in live[turn:] + live[:turn]:
                warm = bool(times[p]) and times[p][-1][0] + times[p][-1][1] < WARM_RUN_S
                status, payload = children[p].ask("warm run" if warm else "run", time_limit)
                if status != "ok":
                    out[p] = (status, payload)
                else:
                    times[p].append(payload)
        for p in pipelines:
            if p in out:
                continue
            status, payload = children[p].ask("stop", time_limit)
            if status != "ok":
                out[p] = (status, payload)
                continue
            runs = times[p][1:]  # without the warm-up
            out[p] = ("ok", {**payload,
                             "attack_s": statistics.median(r[0] for r in runs),
                             "defense_s": statistics.median(r[1] for r in runs),
                             "attack_backend": runs[-1][2], "defense_backend": runs[-1][3]})
    finally:
        for child in children.values():
            child.close()
    return {p: out[p] for p in pipelines}


def run_bench(
    env: str = "chain",
    sizes: Sequence[int] = DEFAULT_SIZES,
    pipelines: Sequence[str] = DEFAULT_PIPELINES,
    repeat: int = DEFAULT_REPEAT,
    time_limit: float = 120.0,
    progress: Progress | None = None,
) -> dict[str, Any]:
    """Time every (size, pipeline) row in forked children: rows, skipped rows and growth exponents.

    The counterpart of the paper's Table 1 (see docs/benchmarks.md for measured results).
    """
    from rdverify.pipelines import get_pipeline

    for p in pipelines:
        get_pipeline(p)
    if repeat < 1:
        raise InvalidInput("--repeat must be at least 1")
    rows: list[Row] = []
    skipped: list[dict[str, Any]] = []
    last: dict[str, tuple[int, float]] = {}
    for size in sizes:
        notes: dict[str, str] = {}
        for p in pipelines:
            if p in last and last[p][1] == math.inf:
                notes[p] = "skipped: a smaller size already exceeded the per-run limit"
            elif p in last:
                s0, t0 = last[p]
                predicted = t0 * (size / s0) ** GROWTH_BY_PIPELINE.get(p, GROWTH_EXPONENT)
                if predicted > HOPELESS * time_limit:
                    notes[p] = (f"skipped: predicted {predicted:.0f} s per run (from {t0:.2f} s at "
                                f"S = {s0}) exceeds the per-run limit {time_limit:g} s")
            if p not in notes and env == "sparse-grid" and p != "sparse" and size > DENSE_MAX_STATES:
                notes[p] = f"skipped: dense pipeline, {size} states would need a dense S×A×S transition array"
        measured = run_rows(env, size, [p for p in pipelines if p not in notes], repeat, time_limit)
        for p in pipelines:
            if p in measured:
                status, payload = measured[p]
                if status == "ok" and isinstance(payload, dict):
                    row = Row(env=env, pipeline=p, **payload)
                    rows.append(row)
                    last[p] = (row.n_states, row.total_s)
                    if progress:
                        progress(f"{env} S={row.n_states} {p}: attack {row.attack_s:.4f} s, "
                                 f"defense {row.defense_s:.4f} s, peak {row.peak_mb:.0f} MB")
                    continue
                notes[p] = f"skipped: {payload}"
                if status == "timeout":
                    last[p] = (size, math.inf)
            skipped.append({"env": env, "n_states": size, "pipeline": p, "note": notes[p]})
            if progress:
                progress(f"{env} S={size} {p}: {notes[p]}")
    for row in rows:
        base = next((r for r in rows if r.pipeline == BASELINE and r.n_states == row.n_states), None)
        row.ratio_to_cvxpy = row.total_s / base.total_s if base is not None and base.total_s > 0 else None
    return {"rows": [asdict(r) for r in rows], "skipped": skipped, "growth": growth(rows)}


def growth(rows: list[Row]) -> dict[str, dict[str, Any]]:
    """Fitted exponent b of total time ∝ S^b per pipeline (least squares in log–log, S ≥ 10)."""
    out = {}
    for p in sorted({r.pipeline for r in rows}):
        pts = [(r.n_states, r.total_s) for r in rows
               if r.pipeline == p and r.n_states >= 10 and r.total_s > 0]
        if len(pts) < 2:
            continue
        x = np.log([s for s, _ in pts])
        y = np.log([t for _, t in pts])
        b = float(np.polyfit(x, y, 1)[0])
        out[p] = {"exponent": b, "sizes": [s for s, _ in pts], "total_s": [t for _, t in pts]}
    return out


# ------------------------------------------------------------------------------ throughput


def random_instance(rng: np.random.Generator) -> tuple[MDP, float]:
    """A random ergodic MDP (S ≤ 8, A ≤ 4), a target and ε (the property suite's scale)."""
    from rdverify.core.mdp import MDP

    S = int(rng.integers(2, 9))
    A = int(rng.integers(2, 5))
    P = rng.dirichlet(np.ones(S), size=(S, A)) * 0.9 + 0.1 / S
    R = rng.uniform(-1.0, 1.0, size=(S, A))
    sigma = rng.dirichlet(np.ones(S))
    gamma = float(rng.uniform(0.5, 0.95))
    target = rng.integers(0, A, size=S)
    eps = float(rng.uniform(0.01, 0.5))
    return MDP(P, R, sigma, gamma, target=target), eps


def property_pipeline(pipeline: str, mdp: MDP, eps: float) -> None:
    """attack → defense → bound quantities ζ, β^μ, μ_min (what every property needs)."""
    from rdverify.core.influence import beta_mu, mu_min, zeta
    from rdverify.pipelines import run_attack, run_defense

    clear_caches()  # nothing carried over from a previous run on the same instance

    att = run_attack(pipeline, mdp, eps)
    dfn = run_defense(pipeline, att.poisoned_mdp)
    zeta(dfn.mdp, dfn.nb, dfn.tight_rows, dfn.psi)
    beta_mu(dfn.nb)
    mu_min(mdp)


@dataclass(frozen=True)
class BatchCount:
    """What :func:`property_batch` did with a block of instances: how many failed (an
    :class:`RdverifyError`, as :func:`property_pipeline` raises) and how many of the attacks and
    defenses the batch did not settle itself and solved alone, through the single-instance path."""

    failures: int
    attacks_alone: int
    defenses_alone: int


def property_batch(cases: Sequence[tuple[MDP, float]]) -> BatchCount:
    """:func:`property_pipeline` of the ``active-set`` pipeline for many instances at once.

    The attacks and defenses by the batched entry points
    (:func:`~rdverify.pipelines.attack.attack_stacked`,
    :func:`~rdverify.pipelines.defense.defend_attacked`: the same methods on all instances
    together, every answer certified as in a single run, any instance they do not settle solved
    alone), then the bound quantities by :func:`bound_quantities_batch`.
    """
    from rdverify.core.neighbour import clear_cache
    from rdverify.pipelines.attack import attack_stacked
    from rdverify.pipelines.defense import defend_attacked

    clear_cache()  # nothing carried over from a previous run on the same instances
    atts = attack_stacked([m for m, _ in cases], [e for _, e in cases])
    batch = defend_attacked(atts)
    done = len(bound_quantities_batch(batch))
    return BatchCount(len(cases) - done, len(atts.alone), len(batch.alone))


def bound_quantities_batch(batch: Any) -> list[tuple[float, float, float]]:
    """(ζ, β^μ, μ_min) for each :class:`~rdverify.pipelines.defense.Defense` of a
    :class:`~rdverify.pipelines.defense.DefenseBatch`, as :func:`property_pipeline` computes them
    (:func:`~rdverify.core.influence.zeta` on the defense, ``beta_mu`` on its Φ, ``mu_min`` on
    the MDP: it has the poisoned MDP's P, σ and γ, all ``mu_min`` uses); the stacked instances
    at once by :func:`~rdverify.core.influence.bound_quantities_stacked` (from the batch's
    arrays: their :class:`Defense` objects are not made), the others one by one.
    """
    from rdverify.core.influence import beta_mu, bound_quantities_stacked, mu_min, zeta

    out: dict[int, tuple[float, float, float]] = {}
    stacked: list[int] = []
    for i in np.flatnonzero(batch.defended).tolist():
        if batch.index[i] < 0:  # not stacked: one by one
            d = batch.results[i]
            out[i] = (zeta(d.mdp, d.nb, d.tight_rows, d.psi), beta_mu(d.nb), mu_min(d.mdp))
        else:
            stacked.append(i)
    if stacked:
        sel = batch.index[stacked]
        every = sel.size == batch.stack.valid.shape[0]  # then sel is every position, in order

        def rows(a: np.ndarray) -> np.ndarray:
            return a if every else a[sel]

        sub = batch.stack if every else batch.stack.take(sel)
        values = bound_quantities_stacked(sub, rows(batch.phi), rows(batch.tight), rows(batch.psi),
                                          rows(batch.psi_target), rows(batch.beta))
        out.update(zip(stacked, values, strict=True))
    return [out[i] for i in sorted(out)]


BATCHED_PIPELINES: dict[str, Callable[[Sequence[tuple[MDP, float]]], BatchCount]] = {
    "active-set": property_batch}
"""Pipelines whose throughput is measured through a batched property pipeline (all instances of a
block at once, every answer certified as in a single run; the others run instance by instance)."""


THROUGHPUT_INSTANCES = 200
"""Default timed instances per pipeline: enough that no one-off cost dominates the rate."""
THROUGHPUT_REPEAT = 5
"""Default timed runs of ``throughput`` (each re-runs every pipeline on the same instances); a
row reports the median rate of its runs."""
WARMUP_INSTANCES = 10
"""Untimed instances per pipeline first (a different seed), to warm up caches and code paths."""
THROUGHPUT_BLOCKS = 5
"""The timed instances run in this many blocks, pipelines interleaved block by block, so that a
change in the machine's load (it is shared) affects every pipeline alike."""


def _import_solver_modules() -> None:
    """Import every backend module up front: a fallback (e.g. HiGHS after a failed basis guess)
    that first happens inside the timed loop would otherwise charge one pipeline a one-off
    import of scipy.optimize (its cost: see docs/benchmarks.md)."""
    import rdverify.pipelines.sparse  # noqa: F401 (and rdverify.core.sparse with it)
    import rdverify.solvers.certification  # noqa: F401
    from rdverify.solvers.registry import import_backends

    import_backends()


@dataclass
class _ThroughputRun:
    """One timed run of :func:`throughput`: per pipeline, its seconds, errors and (batched
    pipelines) the attacks and defenses the batch left to the single-instance path."""

    elapsed: dict[str, float]
    failures: dict[str, int]
    alone: dict[str, list[int]]


def _throughput_run(pipelines: list[str], cases: list[tuple[MDP, float]]) -> _ThroughputRun:
    """Every pipeline once on ``cases``, in THROUGHPUT_BLOCKS blocks, pipelines interleaved."""
    instances = len(cases)
    run = _ThroughputRun(dict.fromkeys(pipelines, 0.0), dict.fromkeys(pipelines, 0),
                         {p: [0, 0] for p in pipelines if p in BATCHED_PIPELINES})
    blocks = max(1, min(THROUGHPUT_BLOCKS, instances))
    bounds = np.linspace(0, instances, blocks + 1).astype(int)
    for b in range(blocks):
        block = cases[bounds[b]:bounds[b + 1]]
        for p in pipelines:
            t0 = time.perf_counter()
            if p in BATCHED_PIPELINES:  # the block's instances at once
                count = BATCHED_PIPELINES[p](block)
                run.failures[p] += count.failures
                run.alone[p][0] += count.attacks_alone
                run.alone[p][1] += count.defenses_alone
            else:
                for mdp, eps in block:
                    try:
                        property_pipeline(p, mdp, eps)
                    except RdverifyError:
                        run.failures[p] += 1  # e.g. a solver error: counted, the instance still took its time
            run.elapsed[p] += time.perf_counter() - t0
    return run


def throughput(pipelines: Sequence[str] = DEFAULT_PIPELINES, instances: int = THROUGHPUT_INSTANCES,
               seed: int = 0, progress: Progress | None = None,
               repeat: int = THROUGHPUT_REPEAT) -> list[dict[str, Any]]:
    """Instances per second per pipeline, on the same seeded instances (warm-up excluded).

    Every backend module is imported and each pipeline runs WARMUP_INSTANCES untimed
    instances first; then ``repeat`` timed runs, each of every pipeline on the same instances
    in THROUGHPUT_BLOCKS blocks with the pipelines interleaved block by block.  A row reports
    the median of its runs' rates (``per_second``; ``seconds``: the median of their times), the
    rate of every run (``per_second_runs``), their number (``runs``) and the most errors (and,
    batched, attacks and defenses solved alone) of any run; ``ratio_to_cvxpy`` is the ratio of
    the medians, ``ratio_to_cvxpy_runs`` the ratio within each run.
    """
    if repeat < 1:
        raise InvalidInput("--repeat must be at least 1")
    pipelines = list(pipelines)
    _import_solver_modules()
    rng = np.random.default_rng(seed)
    cases = [random_instance(rng) for _ in range(instances)]
    warm_rng = np.random.default_rng(seed + 1)
    warm = [random_instance(warm_rng) for _ in range(WARMUP_INSTANCES)]
    for p in pipelines:
        if p in BATCHED_PIPELINES:
            BATCHED_PIPELINES[p](warm)
            continue
        for mdp, eps in warm:
            try:
                property_pipeline(p, mdp, eps)
            except RdverifyError:
                pass
    runs: list[_ThroughputRun] = []
    for k in range(repeat):
        runs.append(_throughput_run(pipelines, cases))
        if progress and repeat > 1:
            each = ", ".join(f"{p} {instances / runs[-1].elapsed[p]:.1f}" for p in pipelines)
            progress(f"throughput run {k + 1}/{repeat}: {each} instances/s")
    out: list[dict[str, Any]] = []
    for p in pipelines:
        rates = [instances / run.elapsed[p] for run in runs]
        errors = max(run.failures[p] for run in runs)
        row: dict[str, Any] = {"pipeline": p, "instances": instances, "runs": repeat,
                               "seconds": statistics.median(run.elapsed[p] for run in runs),
                               "per_second": statistics.median(rates), "per_second_runs": rates,
                               "errors": errors}
        note = ""
        if p in BATCHED_PIPELINES:  # batched: how many answers the batch left to the single-instance path
            att, dfn = (max(run.alone[p][k] for run in runs) for k in (0, 1))
            row.update(batched=True, attacks_alone=att, defenses_alone=dfn)
            note = f", batched; alone: {att} attacks, {dfn} defenses"
        out.append(row)
        if progress:
            progress(f"throughput {p}: {row['per_second']:.1f} instances/s, median of {repeat} "
                     f"({errors} errors{note})")
    base = next((r for r in out if r["pipeline"] == BASELINE), None)
    for row in out:
        row["ratio_to_cvxpy"] = row["per_second"] / base["per_second"] if base else None
        row["ratio_to_cvxpy_runs"] = ([a / c for a, c in zip(row["per_second_runs"], base["per_second_runs"],
                                                             strict=True)] if base else None)
    return out
