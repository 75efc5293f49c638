"""CI only checks that the benchmark command runs on a tiny size (benchmarks are not timed tests)."""

from __future__ import annotations

import json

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
