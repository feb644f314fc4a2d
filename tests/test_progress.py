"""Ordered subtask tracking (no physics): predicates read a plain dict standing in for the scene."""

from __future__ import annotations

from sim.tasks.base import Progress, Subtask


def make(flags: dict, hold=1):
    subs = [Subtask(n, f"do {n}", lambda s, n=n: s[n], hold_steps=hold) for n in ("a", "b", "c")]
    return Progress(subs, flags)


def test_completes_in_order():
    f = {"a": False, "b": False, "c": False}
    p = make(f)
    for step, key in enumerate("abc", start=1):
        f[key] = True
        p.update(f, step)
    assert p.success and p.completed_at == [1, 2, 3]


def test_later_subtask_first_is_a_failure():
    f = {"a": False, "b": False, "c": False}
    p = make(f)
    f["b"] = True
    p.update(f, 1)
    assert not p.success and p.failure == "subtask 'b' completed before 'a'"
    f["a"] = True
    p.update(f, 2)
    assert not p.success, "a failed episode stays failed"


def test_predicate_true_from_the_start_is_not_a_violation_until_it_turns_true_again():
    f = {"a": False, "b": False, "c": True}  # e.g. "drawer closed" holds before it was ever opened
    p = make(f)
    p.update(f, 1)
    assert p.failure is None
    f["c"] = False
    p.update(f, 2)
    f["c"] = True  # closed again before its turn: out of order
    p.update(f, 3)
    assert p.failure is not None and "'c'" in p.failure


def test_hold_steps_require_consecutive_truth():
    f = {"a": True, "b": False, "c": False}
    p = make(f, hold=3)
    p.update(f, 1)
    p.update(f, 2)
    f["a"] = False
    p.update(f, 3)
    f["a"] = True
    p.update(f, 4)
    p.update(f, 5)
    assert p.index == 0
    p.update(f, 6)
    assert p.index == 1 and p.completed_at == [6]
