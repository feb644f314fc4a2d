"""The instruction planner: the sim's own instructions give the sim's own subtasks; paraphrases of every family land
in it with the slots their words name; a task known only from a library episode plans from that episode; free text
that maps to nothing is a clear error."""

from __future__ import annotations

import pytest

from models.planner.families import FAMILIES, slot_hints
from models.planner.instruction import (FAMILY, LIBRARY, EpisodePlanSource, UnknownInstructionError,
                                        plan_instruction)
from models.planner.library_sources import episode_source
from sim.env import AlohaEnv, EnvConfig
from sim.tasks import list_tasks, make_task


def test_every_sim_task_has_a_family():
    assert sorted(FAMILIES) == sorted(list_tasks())


@pytest.mark.parametrize("task", list_tasks())
def test_sim_instruction_plans_the_sims_subtasks(task):
    """For several seeds, the sim's global instruction (+ the scene's arm layout as hints) → exactly the episode's
    subtask instructions, in order."""
    env = AlohaEnv(make_task(task), EnvConfig(render=False))
    try:
        for seed in range(6):
            env.reset(seed=seed)
            want = [s.instruction for s in env.episode.subtasks]
            plan = plan_instruction(env.instruction, hints=slot_hints(task, env.episode.params))
            assert plan.task == task and plan.source == FAMILY
            assert plan.subtasks == want, (seed, env.instruction)
            assert plan.score > 0.99  # the instruction is one of the family's own templates
            assert plan.unresolved == ()
    finally:
        env.close()


# (paraphrase, task, expected subtasks) — no hints: every slot must come from the words
PARAPHRASES = [
    ("please grab the green cube with the left hand", "SingleArmGrasp",
     ["move the left gripper above the green cube", "grasp the green cube with the left gripper",
      "lift the green cube"]),
    ("raise the blue block using the right arm", "SingleArmGrasp",
     ["move the right gripper above the blue cube", "grasp the blue cube with the right gripper",
      "lift the blue cube"]),
    ("put the blue cube in the left bin", "SortCubes",
     ["put the blue cube in the blue bin with the left gripper",
      "put the red cube in the red bin with the right gripper"]),
    ("drop the red cube into its matching basket on the right first, then the blue one", "SortCubes",
     ["put the red cube in the red bin with the right gripper",
      "put the blue cube in the blue bin with the left gripper"]),
    ("lift the rod with two arms", "DualArmLift",
     ["grasp the left end of the bar with the left gripper", "grasp the right end of the bar with the right gripper",
      "lift the bar with both arms"]),
    ("give the red block to the left hand", "Handover",
     ["grasp the red block with the right gripper", "lift the red block to the middle of the table",
      "grasp the red block with the left gripper", "release the red block from the right gripper"]),
    ("transfer the blue brick from the left arm over to the right one", "Handover",
     ["grasp the blue block with the left gripper", "lift the blue block to the middle of the table",
      "grasp the blue block with the right gripper", "release the blue block from the left gripper"]),
    ("with the right gripper open the drawer, then stow the green cube in it and shut it", "DrawerPlace",
     ["open the drawer with the right gripper", "put the green cube in the drawer with the left gripper",
      "close the drawer with the right gripper"]),
    ("put the red cube away in the drawer with the left hand, close the drawer, and then drop the blue cube in "
     "the blue basket", "DrawerThenSort",
     ["open the drawer with the right gripper", "put the red cube in the drawer with the left gripper",
      "close the drawer with the right gripper", "put the blue cube in the blue bin with the right gripper"]),
    ("place the red cube in the red bin on the left side and after that pick up the long rod with both hands",
     "SortThenLift",
     ["put the red cube in the red bin with the left gripper", "grasp the left end of the bar with the left gripper",
      "grasp the right end of the bar with the right gripper", "lift the bar with both arms"]),
]


@pytest.mark.parametrize("text,task,subtasks", PARAPHRASES, ids=[p[1] + str(i) for i, p in enumerate(PARAPHRASES)])
def test_paraphrase_of_every_family(text, task, subtasks):
    plan = plan_instruction(text)
    assert (plan.task, plan.source) == (task, FAMILY)
    assert plan.subtasks == subtasks
    assert plan.instruction == text and plan.matched in FAMILIES[task].templates


def test_paraphrases_cover_every_family():
    assert {p[1] for p in PARAPHRASES} == set(FAMILIES)


def test_opposite_verbs_and_objects_are_told_apart_by_words():
    """MiniLM alone scores "open" ≈ "close" and cube colours alike: the families and slots come from the words."""
    assert plan_instruction("pick up the cube").task == "SingleArmGrasp"
    assert plan_instruction("hand the cube over to the other gripper").task == "Handover"
    assert plan_instruction("put the cube in the drawer").task == "DrawerPlace"
    assert plan_instruction("lift the bar").task == "DualArmLift"
    red, blue = plan_instruction("pick up the red cube"), plan_instruction("pick up the blue cube")
    assert red.slots["color"] == "red" and blue.slots["color"] == "blue"


def test_unsaid_slots_come_from_hints_then_defaults():
    p = plan_instruction("pick up the red cube")
    assert p.unresolved == ("arm",)
    q = plan_instruction("pick up the red cube", hints={"arm": "left"})
    assert q.unresolved == () and q.subtasks[0] == "move the left gripper above the red cube"
    # the words win over a hint
    r = plan_instruction("pick up the red cube with the right gripper", hints={"arm": "left"})
    assert r.slots["arm"] == "right"


STACK = EpisodePlanSource("teleop-7f3a", "StackCubes", "stack the red cube on top of the blue cube",
                          ("grasp the red cube with the right gripper", "place the red cube on the blue cube"))


def test_library_episode_only_task():
    """A task first seen through teleoperated demos: its nearest library episode's subtask sequence."""
    plan = plan_instruction("put the red cube on top of the blue cube", [STACK])
    assert plan.source == LIBRARY and plan.task is None and plan.library_task == "StackCubes"
    assert plan.matched == "teleop-7f3a" and plan.subtasks == list(STACK.subtasks)
    # without it, the same text is unknown (stacking is no family's motion)
    with pytest.raises(UnknownInstructionError, match="stack|known tasks"):
        plan_instruction("stack the red cube on top of the blue cube")


def test_library_variant_wins_only_when_nearer_than_the_family():
    swapped = EpisodePlanSource("var-1", "SortCubes", "put the red cube in the blue bin and the blue cube in the red bin",
                                ("put the red cube in the blue bin with the left gripper",
                                 "put the blue cube in the red bin with the right gripper"))
    plan = plan_instruction("put the red cube in the blue bin and the blue cube in the red bin", [swapped])
    assert plan.source == LIBRARY and plan.subtasks == list(swapped.subtasks)
    # a known family's own phrasing still plans as the family
    assert plan_instruction("sort the cubes by colour, red first", [swapped]).source == FAMILY


def test_library_episode_must_name_the_colours_said():
    """An episode that stacks the red cube is no plan for the green one, however near the sentences are."""
    with pytest.raises(UnknownInstructionError):
        plan_instruction("stack the green cube on top of the blue cube", [STACK], min_score=0.0)


def test_unknown_text_is_a_clear_error():
    with pytest.raises(UnknownInstructionError) as e:
        plan_instruction("make me a sandwich", [STACK])
    msg = str(e.value)
    assert "make me a sandwich" in msg and "SingleArmGrasp" in msg and "1 searched" in msg
    with pytest.raises(UnknownInstructionError, match="yellow"):
        plan_instruction("pick up the yellow cube")  # SingleArmGrasp has red, blue and green cubes
    with pytest.raises(UnknownInstructionError, match="empty"):
        plan_instruction("   ")
    assert issubclass(UnknownInstructionError, ValueError)


def test_episode_source_from_a_library_row():
    row = {"episode_id": "e1", "task": "T", "instruction": "do it",
           "subtasks": [{"name": "b", "instruction": "second", "start": 9, "end": 20},
                        {"name": "a", "instruction": "first", "start": 0, "end": 9}]}
    assert episode_source(row) == EpisodePlanSource("e1", "T", "do it", ("first", "second"))
    with pytest.raises(ValueError, match="no subtasks"):
        EpisodePlanSource("e2", "T", "x", ())


def test_cli_plan(tmp_path, capsys):
    import json

    from app.cli import main

    assert main(["planner", "plan", "grab the green cube with the left hand", "--data-dir", str(tmp_path),
                 "--json"]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["task"] == "SingleArmGrasp" and out["subtasks"][0] == "move the left gripper above the green cube"
    assert main(["planner", "plan", "make me a sandwich", "--data-dir", str(tmp_path)]) == 2
    assert "make me a sandwich" in capsys.readouterr().err


def test_library_sources_read_a_real_library(pytestconfig, tmp_path_factory, tmp_path):
    """A teleoperated-style episode of a new task saved in a real library plans through ``library_sources``."""
    from backend.library import Library, LibraryConfig
    from backend.library.schema import SubtaskSpan
    from library_fixtures import cache_dir, cached_episode, variant
    from models.planner.library_sources import library_sources

    ep = variant(cached_episode(cache_dir(pytestconfig, tmp_path_factory), seed=0), "teleop-stack-1", frames=60,
                 source="teleop")
    ep.task, ep.instruction = "StackCubes", "stack the red cube on top of the blue cube"
    ep.subtasks = [SubtaskSpan("grasp_red", "grasp the red cube with the right gripper", 0, 30),
                   SubtaskSpan("place_red", "place the red cube on the blue cube", 30, 60)]
    lib = Library(LibraryConfig(data_dir=tmp_path, compact_every=0))
    lib.add_episode(ep, demos=[])
    sources = library_sources(lib)
    assert sources == [EpisodePlanSource("teleop-stack-1", "StackCubes", ep.instruction,
                                         ("grasp the red cube with the right gripper",
                                          "place the red cube on the blue cube"))]
    plan = plan_instruction("put the red cube on top of the blue one", sources)
    assert plan.source == LIBRARY and plan.matched == "teleop-stack-1"
