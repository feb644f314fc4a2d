"""``RolloutConfig``: how the closed loop retrieves, refreshes and executes chunks."""

from __future__ import annotations

from dataclasses import asdict, dataclass

EXECUTION_MODES = ("interpolate", "hold")
TRACKERS = ("oracle", "visual")
RETRIEVE_WHEN = ("subtask", "chunk")
CONFIDENCE_THRESHOLD = 0.81  # chosen on validation seeds (the docstring)


@dataclass
class RolloutConfig:
    """Args:
    n_context: N_e, demos retrieved for each chunk's prompt (the paper: 3). 0 runs without context.
    confidence_threshold: the context is refreshed when a chunk's confidence falls below it (the paper: 0.65,
        chosen on its validation split; our small model's confidence is scaled differently, so ours is chosen on
        our validation seeds: at 0.65 the SingleArmGrasp policy never refreshed (its least confident chunk: 0.67)
        and scored 9/50, at 0.81 (the offline Youden threshold) 17/50, at 1.0 17/50 —
        results/pipeline_default/refresh_threshold.md).
        A low-confidence chunk generated with a context retrieved for an earlier observation is thrown away: the
        context is retrieved again for the current observation and the chunk generated again (once). 0: never.
    confidence_key: which confidence of the policy's output the threshold reads ("confidence": mean p(chosen token);
        "confidence_min": the least sure token).
    execution: how a chunk's k labels, one every r control steps (10 Hz at r=5), become 50 Hz actions.
        "interpolate": step r*i + j executes a_i + (j / r) (a_{i+1} - a_i), the last label is held for its r steps.
        A label is the expert's 50 Hz action at frame s + r*i (``TextActionCodec.chunk``), so this reproduces the
        recorded stream between labels (the expert's targets move smoothly); "hold": each label for r steps.
    execute_steps: control steps of each chunk executed before the next is generated (None: all k*r). NOTES: on a
        single-arm pick, re-planning after 2 of 5 actions dropped success from 9/20 to 4/20.
    max_steps: episode limit in control steps (None: the task's own).
    frame_every: with an env that does not render every step (``EnvConfig(render=False)``, what ``run_rollout``
        is given by the evaluation), the cameras are rendered only where something reads them: at every step that
        plans a chunk, and every ``frame_every`` control steps for the subtask tracker and the recording (5: 10 Hz,
        the chunk rate the data was recorded at). A tracker sees ``images == {}`` on the steps in between.
        Rendering the three cameras is most of a control step's cost (NOTES), so this is what makes the loop
        faster than real time; it changes nothing the policy sees.
    tracker: what advances the subtask. "oracle": the simulator's subtask predicates (results say
        ``oracle_subtask: true``); "visual": the learned completion detector on images + proprio
        (``VisualTracker``; ``oracle_subtask: false``).
    tracker_checkpoint: the completion detector's checkpoint (.safetensors), for tracker "visual".
    gate: for tracker "visual", the hysteresis that turns its probabilities into advances, as ``GateConfig``'s
        fields (threshold, consecutive, min_dwell, every; one left out takes GateConfig's default). None: the gate
        stored with the checkpoint (tuned at training on recorded episodes). ``icivla policy eval --gate …
        --partition validation`` tries one in closed loop without touching the evaluation seeds.
    retrieve: when the context is retrieved. "subtask": for the first chunk and when the subtask changes, kept
        otherwise (and refreshed on low confidence) — the paper's runtime. "chunk": for every chunk's observation,
        as nearest-neighbour replay does; what a policy writing its chunk relative to its nearest demo
        (``action_reference="demo"``) needs, since a demo retrieved for an earlier observation is a chunk of an
        earlier phase. Such a policy says so (``retrieves_every_chunk``) and gets "chunk" whatever this says.
    """

    n_context: int = 3
    confidence_threshold: float = CONFIDENCE_THRESHOLD
    confidence_key: str = "confidence"
    execution: str = "interpolate"
    execute_steps: int | None = None
    max_steps: int | None = None
    frame_every: int = 5
    tracker: str = "oracle"
    tracker_checkpoint: str | None = None
    gate: dict | None = None
    retrieve: str = "subtask"

    def __post_init__(self):
        if not 0 <= self.n_context <= 16:
            raise ValueError(f"n_context must be in 0..16, got {self.n_context}")
        if not 0.0 <= self.confidence_threshold <= 1.0:
            raise ValueError(f"confidence_threshold must be in [0, 1], got {self.confidence_threshold}")
        if self.confidence_key not in ("confidence", "confidence_min", "confidence_near"):
            raise ValueError(f"confidence_key must be confidence, confidence_min or confidence_near, "
                             f"got {self.confidence_key!r}")
        if self.retrieve not in RETRIEVE_WHEN:
            raise ValueError(f"retrieve must be one of {RETRIEVE_WHEN}, got {self.retrieve!r}")
        if self.execution not in EXECUTION_MODES:
            raise ValueError(f"execution must be one of {EXECUTION_MODES}, got {self.execution!r}")
        if self.execute_steps is not None and self.execute_steps < 1:
            raise ValueError(f"execute_steps must be >= 1 (or None: the whole chunk), got {self.execute_steps}")
        if self.frame_every < 1:
            raise ValueError(f"frame_every must be >= 1, got {self.frame_every}")
        if self.max_steps is not None and self.max_steps < 1:
            raise ValueError(f"max_steps must be >= 1, got {self.max_steps}")
        if self.tracker not in TRACKERS:
            raise ValueError(f"tracker must be one of {TRACKERS}, got {self.tracker!r}")
        if self.tracker == "visual" and not self.tracker_checkpoint:
            raise ValueError("tracker 'visual' needs tracker_checkpoint (train one with `icivla planner train`)")
        if self.tracker == "oracle" and self.tracker_checkpoint:
            raise ValueError("tracker_checkpoint is only read by tracker 'visual'")
        if self.gate is not None:
            if self.tracker != "visual":
                raise ValueError("gate is only read by tracker 'visual'")
            from models.planner.configuration_detector import GateConfig

            try:
                self.gate = GateConfig(**self.gate).to_dict()  # validated, every field filled in
            except TypeError as e:
                raise ValueError(f"gate: {e}") from e

    def to_dict(self) -> dict:
        return asdict(self)


__all__ = ["EXECUTION_MODES", "RolloutConfig", "TRACKERS"]
