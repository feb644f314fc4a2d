"""The Instruct panel's plan view: the current subtask says which tracker moves it, and under the learned detector a
row where the simulator's predicates disagree with the detector says so (an operator audits the detector there)."""

from __future__ import annotations

from app.viewer.instruct_view import plan_markdown
from backend.runtime.runs.state import RunPlan, RunState

SUBTASKS = ("grasp the red cube", "lift the red cube", "place it in the bin")


def state(**kw) -> RunState:
    plan = RunPlan("SingleArmGrasp", "pick up the red cube", SUBTASKS, "family", 0.9, "pick up")
    kw = {"status": "running", **kw}
    return RunState(id="run-1", message="", instruction="pick up the red cube", plan=plan, task="SingleArmGrasp",
                    subtasks=SUBTASKS, **kw)


def rows(md: str) -> list[str]:
    return [r for r in md.split("\n") if r[:2] in ("1.", "2.", "3.")]


def test_oracle_runs_mark_the_current_row_and_claim_no_disagreement():
    r = rows(plan_markdown(state(oracle_subtask=True, subtask_index=1, subtasks_done=1)))
    assert "~~grasp the red cube~~ ✓" in r[0] and "simulator" not in r[0]
    assert "**▶ lift the red cube**" in r[1] and "(oracle subtask)" in r[1]
    assert r[2] == "3. place it in the bin"


def test_detector_runs_say_where_the_simulator_disagrees():
    agree = rows(plan_markdown(state(oracle_subtask=False, subtask_index=1, subtasks_done=1)))
    assert "(visual detector)" in agree[1] and not any("simulator" in r for r in agree)

    early = rows(plan_markdown(state(oracle_subtask=False, subtask_index=2, subtasks_done=1)))
    assert "not yet" not in early[0]
    assert "~~lift the red cube~~ ✓" in early[1] and "detector: done; the simulator: not yet" in early[1]
    assert "**▶ place it in the bin**" in early[2] and "simulator" not in early[2]

    late = rows(plan_markdown(state(oracle_subtask=False, subtask_index=0, subtasks_done=2)))
    assert "**▶ grasp the red cube**" in late[0] and "the simulator: done; the detector: not yet" in late[0]
    assert "the simulator: done; the detector: not yet" in late[1]
    assert "simulator" not in late[2]


def test_an_ended_run_has_no_current_row():
    r = rows(plan_markdown(state(status="failed", oracle_subtask=False, subtask_index=1, subtasks_done=1)))
    assert not any("▶" in x for x in r) and r[1] == "2. lift the red cube"
