"""A property run shares verified answers between examples with the same input (``Solved``):
the same input gives the answer of the first solve, with the asking example's MDP and read-only
arrays; any other input, an implementation under test, or a run outside ``run_property`` solves
again; and a run still checks every pipeline on every example."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from hypothesis import strategies as st

from rdverify.envs.paper import chain
from rdverify.pipelines import registry
from rdverify.suite import runner
from rdverify.suite.case import Case
from rdverify.suite.context import Context, Solved
from rdverify.suite.property import Kind, holds
from tests.test_reports import make_prop

MDP4 = chain(4).with_target(np.zeros(4, dtype=np.int64))


def counting(monkeypatch: pytest.MonkeyPatch, name: str) -> list[str]:
    """Replace pipeline ``name`` by one that records each attack and defense it solves."""
    calls: list[str] = []
    pipe = registry.PIPELINES[name]

    def attack(*args, **kwargs):
        calls.append("attack")
        return pipe.attack_fn(*args, **kwargs)

    def defense(*args, **kwargs):
        calls.append("defense")
        return pipe.defense_fn(*args, **kwargs)

    monkeypatch.setitem(registry.PIPELINES, name, replace(pipe, attack_fn=attack, defense_fn=defense))
    return calls


def test_the_same_input_is_solved_once_and_handed_out_with_the_asking_mdp(monkeypatch):
    calls = counting(monkeypatch, "active-set")
    solved = Solved()
    first = Context(Case(MDP4, 0.1, 0.2), "active-set", solved=solved)
    same = MDP4.with_rewards(MDP4.R.copy())  # another object, the same bytes
    second = Context(Case(same, 0.1, 0.5), "active-set", solved=solved)
    a1, a2 = first.attack(), second.attack()
    assert calls == ["attack"] and solved.hits == 1
    assert a2.mdp is same and a1.mdp is MDP4
    assert np.array_equal(a1.poisoned, a2.poisoned)
    with pytest.raises(ValueError):
        a2.poisoned[0, 0] = 1.0  # a shared answer cannot be changed by the example it is lent to
    d1, d2 = first.defense(), second.defense(epsilon_defense=0.2)
    assert calls == ["attack", "defense"]
    assert d2.mdp is not d1.mdp and np.array_equal(d2.mdp.R, a2.poisoned)  # the asking example's M̂
    assert np.array_equal(d1.policy, d2.policy)


@pytest.mark.parametrize("change", ["epsilon", "rewards", "target", "gamma", "pipeline", "defense"])
def test_any_other_input_is_solved_again(monkeypatch, change):
    calls = counting(monkeypatch, "active-set")
    solved = Solved()
    Context(Case(MDP4, 0.1, 0.2), "active-set", solved=solved).defense()
    mdp, eps, eps_d, pipe = MDP4, 0.1, 0.2, "active-set"
    if change == "epsilon":
        eps = 0.15
    elif change == "rewards":
        R = MDP4.R.copy()
        R[1, 1] += 0.5
        mdp = MDP4.with_rewards(R)
    elif change == "target":
        mdp = MDP4.with_target(np.array([0, 0, 0, 1]))
    elif change == "gamma":
        mdp = chain(4).with_target(MDP4.target)
        mdp = type(mdp)(mdp.P, mdp.R, mdp.sigma, 0.8, mdp.target, mdp.name)
    elif change == "pipeline":
        pipe = "piqp+scipy"
    else:
        eps_d = 0.3
    Context(Case(mdp, eps, eps_d), pipe, solved=solved).defense()
    expected = ["attack", "defense"] + (["defense"] if change == "defense" else
                                        [] if change == "pipeline" else ["attack", "defense"])
    assert calls == expected


def test_an_implementation_under_test_is_asked_every_time(monkeypatch):
    calls = counting(monkeypatch, "active-set")
    pipe = registry.PIPELINES["active-set"]
    monkeypatch.setitem(registry.PIPELINES, "active-set", replace(pipe, checked=False))
    solved = Solved()
    for _ in range(2):
        Context(Case(MDP4, 0.1, 0.2), "active-set", solved=solved).attack()
    assert calls == ["attack", "attack"] and solved.hits == 0


def test_a_run_shares_answers_and_still_checks_every_pipeline_on_every_example(monkeypatch):
    """One property run whose examples all share the attack input: the attack is solved once per
    pipeline, and every example is checked on every checked pipeline."""
    calls = counting(monkeypatch, "active-set")

    def check(case, ctx):
        ctx.attack()
        return holds(1.0, 0.0, {"lhs": 1.0, "rhs": 0.0})

    prop = make_prop("shared-answers", Kind.CLAIM, check,
                     strategy=lambda: st.sampled_from([0.2, 0.5, 1.0]).map(lambda e: Case(MDP4, 0.1, e)))
    stats = runner.run_property(prop, max_examples=20, all_pipelines=True)  # the hunt's rule
    assert stats.examples >= 3
    for name in registry.checked_pipelines():
        assert stats.pipelines[name] == stats.examples
    assert calls == ["attack"]


def test_a_search_gives_target_its_records_and_ties_only(monkeypatch):
    """Inside run_property the score goes to Hypothesis's target() only when it ties or beats the
    search's best so far (so Hypothesis's Pareto front is not fed every example); outside it,
    every score is observed."""
    observed: list[float] = []
    monkeypatch.setattr(runner, "_target", lambda value, label: observed.append(value))
    margins = [3.0, 1.0, 2.0, 1.0, 5.0, 0.5, 4.0]

    def check(case, ctx):
        return holds(case.epsilon, 0.0, {"lhs": case.epsilon, "rhs": 0.0})

    prop = make_prop("records-only", Kind.CLAIM, check,
                     strategy=lambda: st.sampled_from(margins).map(lambda m: Case(MDP4, m, 1.0)))
    stats = runner.run_property(prop, max_examples=50)
    assert stats.examples > len(observed) >= 1
    assert observed == sorted(observed)  # each observation a record or a tie of the search
    assert observed[-1] == -0.5  # the best margin is observed
    observed.clear()
    for m in margins:  # the property's test called by anything else (HypoFuzz): every score
        runner.check_example(prop, Case(MDP4, m, 1.0))
    assert observed == [-m for m in margins]
    runner._STANDALONE.pop(prop.id, None)
