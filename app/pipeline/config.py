"""``PipelineConfig``: what each stage of ``icivla pipeline run`` runs with, and its named presets.

    config = PipelineConfig.named("default")     # SingleArmGrasp, 2,540 episodes, RD-Encoder, detector, 3 policies
    config = PipelineConfig.named("smoke")       # SingleArmGrasp, 82 episodes, baby models, a 10-rollout loop
    config.stage_inputs("policy")                # what the policy stage's fingerprint covers

A stage's fingerprint covers the fields that change what it produces and the fingerprints of the stages it reads;
how a stage runs (workers, threads) is left out, so a rerun with other ``--workers`` still resumes.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass, field

from backend.library.partitions import LIBRARY, PARTITIONS, POLICY_TRAIN, RETRIEVER_TRAIN, VALIDATION

STAGES = ("data", "library", "retriever", "planner", "policy", "eval")
UPSTREAM = {"data": (), "library": ("data",), "retriever": ("library",), "planner": ("data",),
            "policy": ("retriever",), "eval": ("policy", "planner")}  # each stage reads its upstream's outputs
TRACKERS = ("visual", "oracle")
# the shipped policy's recipe (results/policy_experiments.md rows 12-16): gripper-frame chunks executed by IK,
# gripper-frame goal tokens before the chunk, number embeddings that know their value
POLICY_RECIPE = ("number_embedding=value", "action_frame=ee", "goal_tokens=true", "goal_frame=gripper")
TRAINED_VARIANTS = ("no-context", "naive-icl", "full")  # the main table's trained rows; the ablations need
# retrievers trained without DTW / the semantic filter, which this pipeline does not train
BASELINES = ("nn-replay",)  # evaluated without training: nearest-neighbour replay of the library


@dataclass
class PipelineConfig:
    """Args:
    name: the preset's name; names the state dir (``<data dir>/pipeline/<name>``), the episodes dir
        (``<data dir>/episodes/pipeline-<name>``) and the results (``results/pipeline_<name>.json``).
    tasks: task names for every stage.
    episodes: partition → expert episodes per task (``GenerateConfig.episodes``). The closed loop runs on evaluation
        *seeds*; it never reads recorded evaluation episodes, so none are recorded.
    retriever_config: the RD-Encoder's size ("default": 256-d, the library's vector width, with MiniLM; "baby").
    retriever_cycles, retriever_epochs: mining cycles at most (it stops earlier when the positives settle) and
        epochs per cycle.
    index_library: embed the library with the trained encoder (what ``icivla serve`` retrieves from). Only a
        256-d encoder fits the library's vector column, so the baby encoder cannot be indexed.
    planner_config, planner_steps: the visual completion detector's size ("default" or "baby") and training steps
        (``icivla planner train``: trained on retriever_train, its best step and gate picked on policy_train).
    planner_select_episodes: the step and the gate are picked on policy_train's first N episodes (None: all; the
        default preset's 2,400 would take ~18 min to cache for the detector at the 2.2 episodes/s measured, 100 ~40 s).
    eval_tracker: what advances the subtask in the table's rollouts: "visual" (the planner stage's detector, what
        the paper's runtime does) or "oracle" (the simulator's predicates; the detector is still trained).
    policy_config: the policy's model + schedule preset ("default" or "baby").
    policy_overrides: ``PolicyConfig`` fields over the preset (``--set KEY=VALUE``).
    policy_steps: optimisation steps (None: the preset's; default 2400, baby 300).
    vision_pretrain_steps, vision_start_weight, tower_lr_scale: the image tower's pretraining on hindsight goals
        before the first policy, how often it draws episode starts, and its learning-rate scale afterwards (0:
        frozen) — ``icivla policy train``'s flags of the same names.
    variants: the policy variants trained, each a row of the table (full and naive-icl retrieve with the
        RD-Encoder trained here).
    finetune_from: a variant trained first from scratch; every other variant starts from its checkpoint
        (``--init-from``) for ``finetune_steps`` at ``finetune_lr`` (None: each variant from scratch). The context
        variants train ~4x slower per step (their prompts hold the demos), so they get the recipe's no-context
        run and then learn to read demos, as in rows 14-15 of results/policy_experiments.md.
    baselines: untrained rows of the table (nn-replay).
    eval_episodes: closed-loop rollouts per task and row, on evaluation seeds 0..n-1 of the partition.
    chance: also roll out a policy that holds its start pose on the same seeds: what doing nothing scores.
    seed: seeds the retriever's and the policy's training.
    workers: processes for recording episodes and for the rollouts (not fingerprinted).
    threads: torch threads of the trainings (not fingerprinted; NOTES: 2 threads slow 3-10x under load).
    """

    name: str
    tasks: tuple[str, ...] = ("SingleArmGrasp",)
    episodes: dict[str, int] = field(default_factory=lambda: {
        POLICY_TRAIN: 480, RETRIEVER_TRAIN: 60, LIBRARY: 60, VALIDATION: 20})
    retriever_config: str = "default"
    retriever_cycles: int = 5
    retriever_epochs: int = 3
    index_library: bool = True
    planner_config: str = "default"
    planner_steps: int = 3000
    planner_select_episodes: int | None = 100
    eval_tracker: str = "visual"
    policy_config: str = "default"
    policy_overrides: tuple[str, ...] = ()
    policy_steps: int | None = None
    vision_pretrain_steps: int = 0
    vision_start_weight: float = 1.0
    tower_lr_scale: float = 1.0
    variants: tuple[str, ...] = TRAINED_VARIANTS
    finetune_from: str | None = None
    finetune_steps: int | None = None
    finetune_lr: float | None = None
    baselines: tuple[str, ...] = BASELINES
    eval_episodes: int = 50
    chance: bool = True
    seed: int = 0
    workers: int = 2
    threads: int = 1

    def __post_init__(self):
        self.tasks, self.variants, self.baselines = tuple(self.tasks), tuple(self.variants), tuple(self.baselines)
        self.policy_overrides = tuple(self.policy_overrides)
        if not self.name or not all(ch.isalnum() or ch in "-_" for ch in self.name):
            raise ValueError(f"name must be letters, digits, - or _, got {self.name!r}")
        if not self.tasks:
            raise ValueError("tasks must name at least one task")
        unknown = set(self.episodes) - set(PARTITIONS)
        if unknown:
            raise ValueError(f"unknown partitions {sorted(unknown)}; known: {PARTITIONS}")
        for p in (POLICY_TRAIN, RETRIEVER_TRAIN, LIBRARY, VALIDATION):
            if self.episodes.get(p, 0) < 1:
                raise ValueError(f"every stage needs {p} episodes (>= 1 per task), got {self.episodes}")
        if self.retriever_config not in ("default", "baby") or self.policy_config not in ("default", "baby"):
            raise ValueError("retriever_config and policy_config must be 'default' or 'baby'")
        if self.index_library and self.retriever_config != "default":
            raise ValueError("only the default (256-d) retriever fits the library's vector column: set "
                             "index_library=False for the baby retriever")
        if self.retriever_cycles < 1 or self.retriever_epochs < 1:
            raise ValueError("retriever_cycles and retriever_epochs must be >= 1")
        if self.policy_steps is not None and self.policy_steps < 1:
            raise ValueError(f"policy_steps must be >= 1 (or None: the preset's), got {self.policy_steps}")
        bad = [v for v in self.variants if v not in TRAINED_VARIANTS]
        if bad or len(set(self.variants)) != len(self.variants):
            raise ValueError(f"variants must be distinct names of {TRAINED_VARIANTS}, got {self.variants}")
        if [b for b in self.baselines if b not in BASELINES]:
            raise ValueError(f"baselines must be names of {BASELINES}, got {self.baselines}")
        if not self.variants and not self.baselines:
            raise ValueError("the table needs at least one variant or baseline")
        if self.eval_episodes < 1 or self.workers < 1 or self.threads < 1:
            raise ValueError("eval_episodes, workers and threads must be >= 1")
        if self.planner_config not in ("default", "baby") or self.planner_steps < 1:
            raise ValueError("planner_config must be 'default' or 'baby' and planner_steps >= 1")
        if self.planner_select_episodes is not None and self.planner_select_episodes < 1:
            raise ValueError(f"planner_select_episodes must be >= 1 or None, got {self.planner_select_episodes}")
        if self.eval_tracker not in TRACKERS:
            raise ValueError(f"eval_tracker must be one of {TRACKERS}, got {self.eval_tracker!r}")
        bad = [o for o in self.policy_overrides if "=" not in o]
        if bad:
            raise ValueError(f"policy_overrides are KEY=VALUE pairs, got {bad}")
        if self.vision_pretrain_steps < 0 or self.vision_start_weight <= 0 or self.tower_lr_scale < 0:
            raise ValueError("need vision_pretrain_steps >= 0, vision_start_weight > 0, tower_lr_scale >= 0")
        if self.finetune_from is not None:
            if self.finetune_from not in self.variants:
                raise ValueError(f"finetune_from {self.finetune_from!r} is not one of the variants {self.variants}")
            if self.finetune_steps is None or self.finetune_steps < 1:
                raise ValueError("finetune_from needs finetune_steps >= 1")
        if self.finetune_lr is not None and not 0 < self.finetune_lr < 1:
            raise ValueError(f"finetune_lr must be in (0, 1), got {self.finetune_lr}")

    # ------------------------------------------------------------------------------------------------ presets
    @classmethod
    def default(cls) -> "PipelineConfig":
        """SingleArmGrasp with the shipped policy's recipe at the data scale it needed (results/
        policy_experiments.md rows 12-16). Its first run on 2 cores (README "Whole pipeline",
        results/pipeline_default.json): 2,540 episodes 24.1 min, library 3.3 min (before the row-group reader),
        the RD-Encoder 1.7 min, the detector 2.3 min, the no-context policy ~65 min (window cache ~9 min, vision
        pretraining 3,000 steps 10.7 min, 9,600 steps at 3.5 steps/s 45.2 min), naive-icl 16.6 min and full 22.3
        min (900 steps each at ~1 step/s), the table (4 rows + chance, 50 rollouts each, visual planner) 4.2 min:
        ~140 min without a 20 min pause, against the 120 min target. Its second run, uninterrupted
        (results/pipeline_default_run2.json): data 14.2 min, library 10 s, RD-Encoder 58 s, detector 58 s, policy
        73.5 min (no-context 46.3, naive-icl 15.2, full 12.0), table 3.3 min: 93.1 min."""
        return cls(name="default", episodes={POLICY_TRAIN: 2400, RETRIEVER_TRAIN: 60, LIBRARY: 60, VALIDATION: 20},
                   policy_overrides=POLICY_RECIPE, policy_steps=9600, vision_pretrain_steps=3000,
                   vision_start_weight=8.0, tower_lr_scale=0.0, finetune_from="no-context", finetune_steps=900,
                   finetune_lr=3e-4, threads=2)

    @classmethod
    def smoke(cls) -> "PipelineConfig":
        """CI: every stage on one core in ~3 CPU minutes, baby models, a 10-rollout closed loop.

        The library gets 50 episodes so that the closed loop can beat chance (holding still: 0/10): nearest-neighbour
        replay solved 0/10 of evaluation seeds 0..9 with 20 or 30 library episodes, 2/10 with 40, 3/10 with 50 and
        60. The baby policy does not succeed at any training length tried (0/20 after 300, 1500 and 3000 steps on
        480 policy_train episodes, no-context and full), so the smoke run checks that it runs, not that it grasps."""
        return cls(name="smoke", episodes={POLICY_TRAIN: 24, RETRIEVER_TRAIN: 6, LIBRARY: 50, VALIDATION: 2},
                   retriever_config="baby", retriever_cycles=1, retriever_epochs=1, index_library=False,
                   planner_config="baby", planner_steps=60, eval_tracker="oracle",
                   policy_config="baby", variants=("full",), eval_episodes=10, workers=1)

    @classmethod
    def named(cls, name: str) -> "PipelineConfig":
        makers = {"default": cls.default, "smoke": cls.smoke}
        if name not in makers:
            raise ValueError(f"pipeline config must be one of {sorted(makers)}, got {name!r}")
        return makers[name]()

    # ------------------------------------------------------------------------------------------------ fingerprints
    def generate_config(self):
        from backend.library.generate_config import GenerateConfig

        return GenerateConfig(name=f"pipeline-{self.name}", tasks=self.tasks, episodes=dict(self.episodes))

    def stage_inputs(self, stage: str) -> dict:
        """What ``stage`` produces from (besides its upstream stages' outputs)."""
        if stage == "data":
            return {"generate": self.generate_config().to_dict()}
        if stage == "library":
            return {}
        if stage == "retriever":
            return {"config": self.retriever_config, "cycles": self.retriever_cycles,
                    "epochs": self.retriever_epochs, "seed": self.seed, "index_library": self.index_library}
        if stage == "planner":
            return {"config": self.planner_config, "steps": self.planner_steps, "seed": self.seed,
                    "select_episodes": self.planner_select_episodes}
        if stage == "policy":
            return {"config": self.policy_config, "steps": self.policy_steps, "variants": list(self.variants),
                    "seed": self.seed, "overrides": list(self.policy_overrides),
                    "vision": [self.vision_pretrain_steps, self.vision_start_weight, self.tower_lr_scale],
                    "finetune": [self.finetune_from, self.finetune_steps, self.finetune_lr]}
        if stage == "eval":
            return {"tasks": list(self.tasks), "variants": list(self.variants), "baselines": list(self.baselines),
                    "episodes": self.eval_episodes, "chance": self.chance, "tracker": self.eval_tracker}
        raise ValueError(f"unknown stage {stage!r}; stages: {STAGES}")

    def fingerprints(self) -> dict[str, str]:
        """Stage → a hash of its inputs and of its upstream stages' fingerprints."""
        out: dict[str, str] = {}
        for s in STAGES:
            doc = {"stage": s, "inputs": self.stage_inputs(s), "upstream": [out[u] for u in UPSTREAM[s]]}
            out[s] = hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()[:16]
        return out

    def to_dict(self) -> dict:
        d = asdict(self)
        d["tasks"], d["variants"], d["baselines"] = list(self.tasks), list(self.variants), list(self.baselines)
        d["policy_overrides"] = list(self.policy_overrides)
        return d


__all__ = ["BASELINES", "POLICY_RECIPE", "PipelineConfig", "STAGES", "TRACKERS", "TRAINED_VARIANTS", "UPSTREAM"]
