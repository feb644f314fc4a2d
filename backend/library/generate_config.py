"""``GenerateConfig``: how many expert episodes ``backend.library.generate`` records per partition, and how (noise,
grasp and hover faults, seed offset, cameras, video)."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

from backend.library.lerobot import VideoConfig
from backend.library.partitions import (
    EVALUATION, LIBRARY, PARTITIONS, POLICY_TRAIN, RETRIEVER_TRAIN, SEED_RANGES, VALIDATION, is_noisy,
)


@dataclass
class GenerateConfig:
    """How many expert episodes to record, and how.

    Args:
        name: names the default output directory (``<data dir>/episodes/<name>``).
        tasks: task names; empty = every registered task.
        episodes: partition → successful episodes per task.
        joint_std: DART noise on executed arm joint targets [rad] for the noisy seeds.
        noise_fraction: share of seeds of a noisy partition that run with noise (the rest run clean).
        noisy_partitions: partitions whose episodes get noise. Evaluation never does.
        grasp_shift: largest sideways offset [m] of a *grasp fault* (``sim.experts.runner.grasp_fault``: the
            executed gripper closes beside or on the edge of the object, and the expert records its recovery),
            injected into a ``grasp_fault_fraction`` of the seeds of the noisy partitions, for the tasks whose
            experts regrasp (``sim.experts.REGRASPING``). 0: none.
        hover_shift: largest offset [m] of a *hover fault* (``sim.experts.runner.hover_fault``: the gripper held
            off centre as the expert first starts to descend onto an object, which it corrects) for the other seeds
            of those partitions (the ones without a grasp fault) of the regrasping tasks, and for every seed of those
            partitions of the other tasks (their experts' picks re-centre before descending too; a task whose expert
            never descends onto an object is left as it is). 0: none.
        seed_offset: skip the first this many seeds of every partition's range: new scenes, disjoint from those of
            a run without it (the partitions stay the ranges').
        max_tries_per_episode: seeds tried per wanted episode before a (task, partition) gives up.
        camera_sizes: camera → (width, height) [px]; None keeps EnvConfig's defaults.
        camera_every: render the cameras every this many 50 Hz control steps and hold the image in between
            (5: 10 Hz, the chunk rate the policy and the training cache read; 1: every step, ~3x slower).
        video: how camera frames are encoded.
    """

    name: str = "full"
    tasks: tuple[str, ...] = ()
    episodes: dict[str, int] = field(default_factory=lambda: {
        POLICY_TRAIN: 120, RETRIEVER_TRAIN: 60, LIBRARY: 60, VALIDATION: 20, EVALUATION: 40})
    joint_std: float = 0.02
    noise_fraction: float = 0.5
    noisy_partitions: tuple[str, ...] = (POLICY_TRAIN, RETRIEVER_TRAIN)
    grasp_shift: float = 0.0
    grasp_fault_fraction: float = 0.5
    hover_shift: float = 0.0
    seed_offset: int = 0
    max_tries_per_episode: float = 3.0
    camera_sizes: dict[str, tuple[int, int]] | None = None
    camera_every: int = 5
    video: VideoConfig = field(default_factory=VideoConfig)

    def __post_init__(self):
        unknown = set(self.episodes) - set(PARTITIONS)
        if unknown:
            raise ValueError(f"unknown partitions {sorted(unknown)}; known: {PARTITIONS}")
        if any(n < 0 for n in self.episodes.values()):
            raise ValueError(f"episode counts must be >= 0, got {self.episodes}")
        if EVALUATION in self.noisy_partitions:
            raise ValueError("evaluation episodes always run clean; remove it from noisy_partitions")
        if set(self.noisy_partitions) - set(PARTITIONS):
            raise ValueError(f"unknown noisy partitions {self.noisy_partitions}")
        if self.joint_std < 0 or not 0 <= self.noise_fraction <= 1:
            raise ValueError("joint_std must be >= 0 and noise_fraction in [0, 1]")
        if min(self.grasp_shift, self.hover_shift) < 0 or not 0 <= self.grasp_fault_fraction <= 1:
            raise ValueError("grasp_shift and hover_shift must be >= 0 and grasp_fault_fraction in [0, 1]")
        if self.seed_offset < 0:
            raise ValueError(f"seed_offset must be >= 0, got {self.seed_offset}")
        if self.max_tries_per_episode < 1:
            raise ValueError("max_tries_per_episode must be >= 1")
        if self.camera_every < 1:
            raise ValueError(f"camera_every must be >= 1, got {self.camera_every}")
        for p, n in self.episodes.items():
            if n * self.max_tries_per_episode + 2 + self.seed_offset > len(SEED_RANGES[p]):
                raise ValueError(f"{p}: {n} episodes could need more seeds than its range holds")

    @classmethod
    def full(cls) -> "GenerateConfig":
        """300 episodes per task over the partitions (~2100 in all)."""
        return cls()

    @classmethod
    def bench(cls) -> "GenerateConfig":
        """2 episodes per task (one noisy policy_train, one clean evaluation) over every task: the throughput run."""
        return cls(name="bench", episodes={POLICY_TRAIN: 1, EVALUATION: 1})

    @classmethod
    def tiny(cls) -> "GenerateConfig":
        """1 episode per partition of the two shortest tasks, for CI and a first look."""
        return cls(name="tiny", tasks=("SingleArmGrasp", "DualArmLift"), episodes={p: 1 for p in PARTITIONS})

    @classmethod
    def named(cls, name: str) -> "GenerateConfig":
        makers = {"tiny": cls.tiny, "bench": cls.bench, "full": cls.full}
        if name not in makers:
            raise ValueError(f"config must be one of {sorted(makers)}, got {name!r}")
        return makers[name]()

    def task_list(self) -> list[str]:
        from sim.tasks import list_tasks

        known = list_tasks()
        tasks = list(self.tasks) or known
        unknown = [t for t in tasks if t not in known]
        if unknown:
            raise ValueError(f"unknown tasks {unknown}; known: {known}")
        return tasks

    def noisy(self, partition: str, seed: int) -> bool:
        return partition in self.noisy_partitions and self.joint_std > 0 and is_noisy(seed, self.noise_fraction)

    def fault(self, task: str, partition: str, seed: int) -> str | None:
        """The fault the episode of ``seed`` gets: "grasp", "hover" or None (see ``grasp_shift``, ``hover_shift``)."""
        from sim.experts import REGRASPING

        if partition not in self.noisy_partitions:
            return None
        if task in REGRASPING and is_noisy(seed, self.grasp_fault_fraction):
            return "grasp" if self.grasp_shift > 0 else None
        return "hover" if self.hover_shift > 0 else None

    def fault_shifts(self, task: str, partition: str, seed: int) -> dict[str, float]:
        """RecordJob's grasp_shift / hover_shift for the episode of ``seed``."""
        f = self.fault(task, partition, seed)
        return {"grasp_shift": self.grasp_shift if f == "grasp" else 0.0,
                "hover_shift": self.hover_shift if f == "hover" else 0.0}

    def to_dict(self) -> dict:
        d = asdict(self)
        d["tasks"] = list(self.tasks)
        d["noisy_partitions"] = list(self.noisy_partitions)
        return d


__all__ = ["GenerateConfig"]
