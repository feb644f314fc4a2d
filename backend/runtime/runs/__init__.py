"""Instruction-driven runs: free text → plan → a closed-loop rollout on the workbench's robot, followed by the API
and the Instruct panel alike.

    manager = RunManager(policy_session, policies=lambda: load_policies("data"), library=provider).load_async()
    state = manager.start("open the drawer, put the cube inside and close it")   # UnknownInstructionError: nothing runs
    manager.get(state.id).status, manager.get(state.id).references, manager.get(state.id).events
    manager.stop(state.id); manager.recording(state.id)

Modules: ``manager`` (RunManager), ``state`` (RunState, RunReference, RunEvent, RunPlan), ``policies`` (PolicyChoice,
load_policies: a learned checkpoint, else nearest-neighbour replay), ``errors``.
"""

from backend.runtime.runs.errors import RunNotFound, RunsUnavailable
from backend.runtime.runs.manager import MAX_N_CONTEXT, RunManager
from backend.runtime.runs.policies import LEARNED, NN_REPLAY, PolicyChoice, load_policies
from backend.runtime.runs.state import ENDED, STATUSES, RunEvent, RunPlan, RunReference, RunState

__all__ = ["ENDED", "LEARNED", "MAX_N_CONTEXT", "NN_REPLAY", "PolicyChoice", "RunEvent", "RunManager", "RunNotFound",
           "RunPlan", "RunReference", "RunState", "RunsUnavailable", "STATUSES", "load_policies"]
