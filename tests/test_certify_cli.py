"""``rdverify certify`` and ``rdverify check-cert`` on the command line (issue 11)."""

from __future__ import annotations

import json

from rdverify.cli import main
from rdverify.core.io import read_json, write_json_atomic
from tests.test_exact_certify import report_for


def _report_file(tmp_path) -> str:
    report = report_for("canary-target-certifies", tmp_path)
    path = tmp_path / "report.json"
    write_json_atomic(path, report)
    return str(path)


def test_certify_prints_the_verdict_and_writes_a_checkable_certificate(tmp_path, capsys) -> None:
    report, cert = _report_file(tmp_path), tmp_path / "cert.json"
    assert main(["certify", report, "--out", str(cert)]) == 0
    out = capsys.readouterr().out
    assert "verdict: certified counterexample (exact margin -" in out
    assert main(["check-cert", str(cert)]) == 0
    assert capsys.readouterr().out.startswith("certificate verified: certified counterexample")
    data = read_json(cert)
    assert isinstance(data, dict) and data["format"] == "rdverify.certificate/1"
    from tests.test_docs import assert_invalid, assert_valid

    assert_valid("certificate", data)
    assert_invalid("certificate", {**data, "verdict": "probably"})
    assert all(isinstance(x, str) for row in data["instance"]["transitions"][0] for x in row)


def test_json_output_is_one_document(tmp_path, capsys) -> None:
    report, cert = _report_file(tmp_path), tmp_path / "cert.json"
    assert main(["certify", report, "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["verdict"] == "certified counterexample" and data["margin"]["fraction"].startswith("-")
    write_json_atomic(cert, data)
    assert main(["check-cert", str(cert), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["valid"] is True


def test_tampered_certificate_is_rejected_in_one_line(tmp_path, capsys) -> None:
    report, cert = _report_file(tmp_path), tmp_path / "cert.json"
    assert main(["certify", report, "--out", str(cert)]) == 0
    data = read_json(cert)
    assert isinstance(data, dict)
    data["verdict"] = "not a counterexample"
    write_json_atomic(cert, data)
    capsys.readouterr()
    assert main(["check-cert", str(cert)]) == 1
    err = capsys.readouterr().err
    assert err.startswith("rdverify: certificate rejected: the verdict is") and err.count("\n") == 1


def test_bad_input_is_one_line_exit_2(tmp_path, capsys) -> None:
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    for cmd in (["certify", str(bad)], ["check-cert", str(bad)]):
        try:
            status = main(cmd)
        except SystemExit as exc:
            status = int(exc.code or 0)
        assert status == 2
        err = capsys.readouterr().err
        assert err.startswith("rdverify: error: ") and err.count("\n") == 1
    bad.write_text(json.dumps({"format": "rdverify.report/1", "instance": {}}))
    try:
        status = main(["certify", str(bad)])
    except SystemExit as exc:
        status = int(exc.code or 0)
    assert status == 2 and "rdverify: error: " in capsys.readouterr().err


def test_reports_replay_and_summaries_carry_the_exact_verdict(tmp_path) -> None:
    from rdverify.campaign.replay import replay
    from rdverify.campaign.reports import read_report
    from rdverify.campaign.summary import certifications
    from tests.test_docs import assert_valid
    from tests.test_exact_certify import FOUND

    report = report_for("canary-target-certifies", tmp_path)
    assert report["certification"]["verdict"] == "certified counterexample"
    assert report["certification"]["margin"].startswith("-")
    assert_valid("report", report)
    path = tmp_path / "failures" / f"{report['id']}.json"
    assert "**Exact certification**: certified counterexample" in path.with_suffix(".md").read_text()
    result = replay(read_report(path))
    assert result.certification["verdict"] == "certified counterexample"
    assert "exact: certified counterexample" in result.message
    assert result.to_dict()["certification"] == result.certification
    (row,) = certifications([str(path)])
    assert row["verdict"] == "certified counterexample" and row["margin"] == report["certification"]["margin"]
    assert "canary-target-certifies" in FOUND
