"""CI only checks that the benchmark command runs on a tiny size (benchmarks are not timed tests)."""

from __future__ import annotations

import json

import pytest

from rdverify.cli import main


def test_bench_tiny_json(capsys):
    assert main(["bench", "--sizes", "4", "--repeat", "1", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    rows = out["rows"]
    assert {r["pipeline"] for r in rows} >= {"piqp+scipy", "cvxpy+cvxpy", "active-set", "sparse", "reference"}
    for r in rows:
        assert set(r) >= {"env", "n_states", "n_actions", "pipeline", "attack_s", "defense_s", "peak_mb",
                          "ratio_to_cvxpy"}
        assert r["env"] == "chain" and r["n_states"] == 4
    assert [r["ratio_to_cvxpy"] for r in rows if r["pipeline"] == "cvxpy+cvxpy"] == [1.0]


def test_bench_sparse_grid_and_table(capsys):
    assert main(["bench", "--env", "sparse-grid", "--sizes", "16", "--pipelines", "sparse,piqp+scipy",
                 "--repeat", "1"]) == 0
    out = capsys.readouterr().out
    assert "sparse" in out and "peak MB" in out


def test_bench_skips_rows_over_the_limit(capsys):
    assert main(["bench", "--sizes", "4,10", "--pipelines", "cvxpy+cvxpy", "--repeat", "1",
                 "--time-limit", "1e-6", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["rows"] == []
    notes = [s["note"] for s in out["skipped"]]
    assert len(notes) == 2 and all(n.startswith("skipped:") for n in notes)


def test_bench_throughput_tiny(capsys):
    assert main(["bench", "--throughput", "--instances", "1", "--pipelines", "active-set,cvxpy+cvxpy",
                 "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert {r["pipeline"] for r in out["throughput"]} == {"active-set", "cvxpy+cvxpy"}
    assert all(r["per_second"] > 0 for r in out["throughput"])


def test_bench_throughput_repeat_reports_medians(capsys):
    """--repeat K re-runs every pipeline K times on the same instances; each row gives the median
    rate, every run's rate and the count, and the ratio of the medians (and within each run)."""
    import statistics

    assert main(["bench", "--throughput", "--instances", "2", "--repeat", "3", "--pipelines",
                 "active-set,cvxpy+cvxpy", "--json"]) == 0
    rows = {r["pipeline"]: r for r in json.loads(capsys.readouterr().out)["throughput"]}
    for r in rows.values():
        assert r["runs"] == 3 and len(r["per_second_runs"]) == 3
        assert r["per_second"] == statistics.median(r["per_second_runs"])
    a, c = rows["active-set"], rows["cvxpy+cvxpy"]
    assert a["ratio_to_cvxpy"] == a["per_second"] / c["per_second"] and c["ratio_to_cvxpy"] == 1.0
    assert a["ratio_to_cvxpy_runs"] == [x / y for x, y in zip(a["per_second_runs"], c["per_second_runs"],
                                                               strict=True)]
    assert main(["bench", "--throughput", "--instances", "1", "--repeat", "2",
                 "--pipelines", "active-set"]) == 0
    text = capsys.readouterr().out
    assert "instances/s (median)" in text and "runs" in text


def test_bench_throughput_defaults_to_five_runs(capsys):
    assert main(["bench", "--throughput", "--instances", "1", "--pipelines", "active-set", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["throughput"][0]["runs"] == 5
    with pytest.raises(SystemExit) as exc:
        main(["bench", "--throughput", "--instances", "1", "--repeat", "0"])
    assert exc.value.code == 2


def test_bench_rows_of_a_size_are_interleaved(monkeypatch):
    """run_rows asks every row's child in turn, the order rotating each round; a child that dies
    is a skipped row with a note, never a crash."""
    import os

    from rdverify.tools import bench

    asked: list[str] = []
    real_ask = bench._RowChild.ask

    def ask(self, command, time_limit):
        asked.append(f"{self.pipeline}:{command}")
        return real_ask(self, command, time_limit)

    monkeypatch.setattr(bench._RowChild, "ask", ask)
    out = bench.run_rows("chain", 4, ["active-set", "reference"], 2, 60.0)
    assert [s for s, _ in out.values()] == ["ok", "ok"]
    assert asked == ["active-set:run", "reference:run",  # the warm-up round
                     "reference:warm run", "active-set:warm run",  # rotated; short runs warm up again
                     "active-set:warm run", "reference:warm run",
                     "active-set:stop", "reference:stop"]
    assert out["active-set"][1]["attack_backend"]

    import rdverify.pipelines

    monkeypatch.setattr(rdverify.pipelines, "run_attack", lambda *a, **k: os._exit(3))
    out = bench.run_rows("chain", 4, ["active-set"], 1, 60.0)
    assert out == {"active-set": ("error", "the benchmark process died (out of memory?)")}


def test_bench_row_error_is_reported_from_the_child():
    """An error the child raises before its first run (here: building the instance) is the row's
    note, also when the child has already gone by the time it is asked."""
    from rdverify.tools import bench

    child = bench._RowChild("no-such-env", 4, "active-set", None)
    child.proc.join(30)  # gone, its error unread
    status, note = child.ask("run", 60.0)
    assert status == "error" and note.startswith("InvalidInput: unknown environment 'no-such-env'")
    out = bench.run_rows("no-such-env", 4, ["active-set"], 1, 60.0)
    assert out["active-set"] == ("error", note)
