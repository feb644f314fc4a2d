"""``PipelineConfig``: what each stage of ``icivla pipeline run`` runs with, and its named presets.

    config = PipelineConfig.named("default")     # SingleArmGrasp, 620 episodes, RD-Encoder, 3 policy variants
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

STAGES = ("data", "library", "retriever", "policy", "eval")
UPSTREAM = {"data": (), "library": ("data",), "retriever": ("library",), "policy": ("retriever",),
            "eval": ("policy",)}  # each stage reads its upstream's outputs (and, through them, theirs)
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
    policy_config: the policy's model + schedule preset ("default" or "baby").
    policy_steps: optimisation steps (None: the preset's; default 2400, baby 300).
    variants: the policy variants trained, each a row of the table (full and naive-icl retrieve with the
        RD-Encoder trained here).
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
    policy_config: str = "default"
    policy_steps: int | None = None
    variants: tuple[str, ...] = TRAINED_VARIANTS
    baselines: tuple[str, ...] = BASELINES
    eval_episodes: int = 50
    chance: bool = True
    seed: int = 0
    workers: int = 2
    threads: int = 1

    def __post_init__(self):
        self.tasks, self.variants, self.baselines = tuple(self.tasks), tuple(self.variants), tuple(self.baselines)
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

    # ------------------------------------------------------------------------------------------------ presets
    @classmethod
    def default(cls) -> "PipelineConfig":
        """The measured SingleArmGrasp shape (2 cores): 620 episodes ~4.3 min, library ~15 s, the RD-Encoder
        (stops after ~3 cycles) ~2 min, three policies of 2400 steps ~12 min each at one thread, the table
        (4 rows x 50 rollouts) ~5 min: ~50 min of the 120 min target."""
        return cls(name="default")

    @classmethod
    def smoke(cls) -> "PipelineConfig":
        """CI: every stage on one core in ~3 CPU minutes, baby models, a 10-rollout closed loop.

        The library gets 50 episodes so that the closed loop can beat chance (holding still: 0/10): nearest-neighbour
        replay solved 0/10 of evaluation seeds 0..9 with 20 or 30 library episodes, 2/10 with 40, 3/10 with 50 and
        60. The baby policy does not succeed at any training length tried (0/20 after 300, 1500 and 3000 steps on
        480 policy_train episodes, no-context and full), so the smoke run checks that it runs, not that it grasps."""
        return cls(name="smoke", episodes={POLICY_TRAIN: 24, RETRIEVER_TRAIN: 6, LIBRARY: 50, VALIDATION: 2},
                   retriever_config="baby", retriever_cycles=1, retriever_epochs=1, index_library=False,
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
        if stage == "policy":
            return {"config": self.policy_config, "steps": self.policy_steps, "variants": list(self.variants),
                    "seed": self.seed}
        if stage == "eval":
            return {"tasks": list(self.tasks), "variants": list(self.variants), "baselines": list(self.baselines),
                    "episodes": self.eval_episodes, "chance": self.chance, "tracker": "oracle"}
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
        return d


__all__ = ["BASELINES", "PipelineConfig", "STAGES", "TRAINED_VARIANTS", "UPSTREAM"]
