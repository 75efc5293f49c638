"""certify's concurrent run of the checker: the same verdicts and rejections as in-process, and a
dead checker process is an infrastructure failure that only makes the check run again here."""

from __future__ import annotations

import copy
import os
import signal

import pytest

from rdverify.exact import selfcheck
from rdverify.exact.check import Rejected, check_certificate
from tests.test_exact_benchmark import time_certify


@pytest.fixture(scope="module")
def small(tmp_path_factory) -> dict:
    return time_certify(4, "thm2-influence-bound", str(tmp_path_factory.mktemp("small")))[1]


def _tampered(cert: dict) -> dict:
    bad = copy.deepcopy(cert)
    bad["verdict"] = "certified counterexample" if cert["verdict"] != "certified counterexample" else (
        "not a counterexample"
    )
    return bad


def test_the_concurrent_checker_accepts_and_rejects_as_in_process(small, monkeypatch) -> None:
    bad = _tampered(small)
    with pytest.raises(Rejected) as here:
        check_certificate(copy.deepcopy(bad))
    accept, reject = (selfcheck.ConcurrentCheck(small["instance"]) for _ in range(2))

    def not_here(cert, prepared=None):  # patched after the fork: the children keep the checker
        raise AssertionError("the verdict must come from the checker process")

    monkeypatch.setattr(selfcheck, "check_certificate", not_here)
    accept.check(copy.deepcopy(small))  # accepted: no error
    with pytest.raises(Rejected) as there:
        reject.check(bad)
    assert str(there.value) == str(here.value)


def test_a_certificate_of_another_instance_is_prepared_again(small, tmp_path) -> None:
    other = time_certify(3, "thm2-influence-bound", str(tmp_path))[1]
    selfcheck.ConcurrentCheck(small["instance"]).check(other)  # other's own Φ, not small's


def test_a_dead_checker_process_means_the_check_runs_in_process(small) -> None:
    for cert, rejected in ((copy.deepcopy(small), False), (_tampered(small), True)):
        check = selfcheck.ConcurrentCheck(small["instance"])
        os.kill(check._proc.pid, signal.SIGKILL)
        check._proc.join()
        if rejected:
            with pytest.raises(Rejected):
                check.check(cert)
        else:
            check.check(cert)


def test_certify_checks_large_instances_concurrently(monkeypatch, tmp_path) -> None:
    used = []
    real = selfcheck.ConcurrentCheck.check

    def spy(self, cert):
        used.append(cert["instance"]["states"])
        return real(self, cert)

    monkeypatch.setattr(selfcheck.ConcurrentCheck, "check", spy)
    monkeypatch.setattr(selfcheck, "CONCURRENT_MIN_PAIRS", 20)
    cert = time_certify(4, "conj-hat-influence-general", str(tmp_path))[1]  # 4 × 5 = 20 pairs
    # the report's own certification (write_report) and the certificate itself
    assert used and set(used) == {4} and check_certificate(cert)["verdict"] == cert["verdict"]
    used.clear()
    time_certify(3, "conj-hat-influence-general", str(tmp_path))  # 15 pairs: in-process
    assert used == []


def test_no_concurrent_checker_below_the_threshold_or_in_a_daemon(small, monkeypatch) -> None:
    assert selfcheck.start(small["instance"]) is None  # 4 × 5 pairs < CONCURRENT_MIN_PAIRS
    monkeypatch.setattr(selfcheck, "CONCURRENT_MIN_PAIRS", 1)
    check = selfcheck.start(small["instance"])
    assert check is not None
    check.close()
    monkeypatch.setattr(selfcheck.mp.current_process(), "daemon", True, raising=False)
    assert selfcheck.start(small["instance"]) is None


def test_a_checked_attack_is_reused_only_for_the_same_entry(small) -> None:
    from rdverify.exact.check import check_main_attack, prepare

    prepared = prepare(small["instance"])
    main = check_main_attack(prepared, small["attacks"]["R_bar"])
    assert check_certificate(copy.deepcopy(small), prepared, main)["verdict"] == small["verdict"]
    bad = copy.deepcopy(small)  # another λ: the entry differs, so it is proved again (and fails)
    bad["attacks"]["R_bar"]["duals"][0] = "1" if bad["attacks"]["R_bar"]["duals"][0] != "1" else "2"
    with pytest.raises(Rejected, match="attack R_bar"):
        check_certificate(bad, prepared, main)
    with pytest.raises(Rejected, match="attack R_bar"):
        check_main_attack(prepared, bad["attacks"]["R_bar"])


def test_the_attack_stage_then_the_certificate(small) -> None:
    check = selfcheck.ConcurrentCheck(small["instance"])
    check.attack(small["attacks"]["R_bar"])
    check.check(copy.deepcopy(small))
    bad = copy.deepcopy(small)
    bad["attacks"]["R_bar"]["duals"][0] = "1" if bad["attacks"]["R_bar"]["duals"][0] != "1" else "2"
    check = selfcheck.ConcurrentCheck(small["instance"])
    check.attack(small["attacks"]["R_bar"])  # the genuine entry first, a different one in the certificate
    with pytest.raises(Rejected, match="attack R_bar"):
        check.check(bad)


def test_a_checked_defense_lp_is_reused_only_for_the_same_entry_and_attack(small) -> None:
    """check_defense_lp's result stands in the full check for an identical entry checked against
    this very attack; an altered w, or an LP checked against another attack object, is proved
    again (and the altered one rejected).  A repeated entry is checked once."""
    from rdverify.exact.check import check_defense_lp, check_main_attack, prepare

    prepared = prepare(small["instance"])
    main = check_main_attack(prepared, small["attacks"]["R_bar"])
    entries = list(small["defenses"].values())
    lps: list = []
    for d in entries:
        lps.append(check_defense_lp(prepared, main, d, lps))
    assert lps[0] is check_defense_lp(prepared, main, entries[0], lps)  # not checked again
    assert check_certificate(copy.deepcopy(small), prepared, main, lps)["verdict"] == small["verdict"]
    name = next(n for n, d in small["defenses"].items() if d["w"])
    bad = copy.deepcopy(small)
    bad["defenses"][name]["w"][0] = "7"
    with pytest.raises(Rejected, match=f"defense {name}"):
        check_certificate(copy.deepcopy(bad), prepared, main, lps)
    forged = [type(lp)(lp.main, _lp_key_of(bad, name), lp.result) for lp in lps]  # right key,
    other = check_main_attack(prepared, small["attacks"]["R_bar"])  # but another attack object
    with pytest.raises(Rejected, match=f"defense {name}"):
        check_certificate(copy.deepcopy(bad), prepared, other, forged)


def _lp_key_of(cert: dict, name: str):
    d = cert["defenses"][name]
    return ([int(k) for k in d["theta"]], d["psi"], d["y"], d["w"])


def test_the_defense_stage_then_the_certificate(small) -> None:
    check = selfcheck.ConcurrentCheck(small["instance"])
    check.attack(small["attacks"]["R_bar"])
    for d in small["defenses"].values():
        check.defense(d)
    check.check(copy.deepcopy(small))
    name = next(n for n, d in small["defenses"].items() if d["w"])
    bad = copy.deepcopy(small)
    bad["defenses"][name]["w"][0] = "7"
    check = selfcheck.ConcurrentCheck(small["instance"])
    check.attack(small["attacks"]["R_bar"])
    for d in small["defenses"].values():  # the genuine entries first, an altered one in the certificate
        check.defense(d)
    with pytest.raises(Rejected, match=f"defense {name}"):
        check.check(bad)


@pytest.fixture(scope="module")
def rays(tmp_path_factory) -> dict:
    cert = time_certify(4, "lemma8-worst-case", str(tmp_path_factory.mktemp("rays")))[1]
    assert len(cert["attacks"]) > 1  # attacks of R̂ and of rewards built on it
    return cert


def test_a_checked_other_attack_is_reused_only_for_the_same_entry_and_rewards(rays) -> None:
    """check_attack's result stands in the full check for an identical entry on the same R; an
    altered λ is proved again (and rejected), and so is an entry checked on another R."""
    from rdverify.exact.check import check_attack, check_main_attack, prepare

    prepared = prepare(rays["instance"])
    main = check_main_attack(prepared, rays["attacks"]["R_bar"])
    names = [n for n in rays["attacks"] if n != "R_bar"]
    others = [
        check_attack(prepared, main, {"name": n, "entry": rays["attacks"][n], "rewards": rays["rewards"]})
        for n in names
    ]
    assert check_certificate(copy.deepcopy(rays), prepared, main, (), others)["verdict"] == rays["verdict"]
    name = names[-1]
    bad = copy.deepcopy(rays)
    duals = bad["attacks"][name]["duals"]
    duals[0] = "1" if duals[0] != "1" else "2"
    with pytest.raises(Rejected, match=f"attack {name}"):
        check_certificate(copy.deepcopy(bad), prepared, main, (), others)
    # the altered entry as if checked early on other rewards (R̄'s): its R differs, so not reused
    forged = type(main)(bad["attacks"][name], main.poisoned, main.duals, main.gaps, main.unique, main.rewards)
    with pytest.raises(Rejected, match=f"attack {name}"):
        check_certificate(copy.deepcopy(bad), prepared, main, (), [forged])


def test_the_other_attack_stage_then_the_certificate(rays) -> None:
    names = [n for n in rays["attacks"] if n != "R_bar"]
    for cert, rejected in ((rays, False), (_with_other_duals_altered(rays, names[-1]), True)):
        check = selfcheck.ConcurrentCheck(rays["instance"])
        check.attack(rays["attacks"]["R_bar"])
        for n in names:  # the genuine entries first
            check.other_attack(n, rays["attacks"][n], rays["rewards"])
        if rejected:
            with pytest.raises(Rejected, match=f"attack {names[-1]}"):
                check.check(copy.deepcopy(cert))
        else:
            check.check(copy.deepcopy(cert))


def _with_other_duals_altered(cert: dict, name: str) -> dict:
    bad = copy.deepcopy(cert)
    duals = bad["attacks"][name]["duals"]
    duals[0] = "1" if duals[0] != "1" else "2"
    return bad
