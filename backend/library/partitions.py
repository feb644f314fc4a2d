"""Which partition an episode belongs to: a pure function of its seed, by disjoint seed ranges.

Every task draws its initial state from ``seed`` alone, so a seed names one initial state per task. Giving each
partition its own fixed seed range, the same for every task, means no evaluation initial state (nor the trajectory an
expert or a policy produces from it) can be recorded into policy_train, retriever_train or the library, and recording
more episodes later only takes further seeds from the same ranges: no seed ever moves across partitions.

    partition_of(400_003)          # 'evaluation'
    partition_seeds("library", 3)  # [200000, 200001, 200002]
"""

from __future__ import annotations

import math

# The partitions, spelled once (the order fixes their seed ranges below: never reorder).
POLICY_TRAIN, RETRIEVER_TRAIN, LIBRARY, VALIDATION, EVALUATION = PARTITIONS = (
    "policy_train", "retriever_train", "library", "validation", "evaluation")

SEED_BLOCK = 100_000  # seeds per partition; far more than any configuration records

# partition → range of its seeds, [start, stop). Fixed forever: changing it would move seeds across partitions.
SEED_RANGES: dict[str, range] = {p: range(i * SEED_BLOCK, (i + 1) * SEED_BLOCK) for i, p in enumerate(PARTITIONS)}

TRAINING_PARTITIONS = (POLICY_TRAIN, RETRIEVER_TRAIN, LIBRARY)  # whatever a model learns from or retrieves

# Any seed an episode (or a teleop session) may use: 0..2**31 - 1. The simulator takes any non-negative integer
# (``np.random.default_rng``) and ``sim.gym_env`` draws from this range; every partition's range lies inside it, it
# fits the library's int64 columns and a JavaScript number exactly. The API and the library reject anything else.
SEED_MAX = 2**31 - 1


class SeedOutOfRangeError(ValueError):
    pass


def partition_of(seed: int) -> str:
    """The partition that owns ``seed``; raises SeedOutOfRangeError outside every range."""
    for name, r in SEED_RANGES.items():
        if seed in r:
            return name
    raise SeedOutOfRangeError(f"seed {seed} lies in no partition's range "
                              f"({', '.join(f'{p}: {r.start}..{r.stop - 1}' for p, r in SEED_RANGES.items())})")


def seed_range(partition: str) -> range:
    if partition not in SEED_RANGES:
        raise ValueError(f"partition must be one of {PARTITIONS}, got {partition!r}")
    return SEED_RANGES[partition]


def partition_seeds(partition: str, n: int, offset: int = 0) -> list[int]:
    """The ``n`` seeds of ``partition`` starting ``offset`` seeds into its range."""
    r = seed_range(partition)
    if offset < 0 or n < 0 or offset + n > len(r):
        raise SeedOutOfRangeError(f"{partition} has {len(r)} seeds; asked for {n} from offset {offset}")
    return list(r[offset : offset + n])


def is_noisy(seed: int, fraction: float) -> bool:
    """Whether the episode of ``seed`` runs with noise on its executed actions, for a noisy ``fraction`` of seeds.

    Spread evenly along each range, starting with its first seed (fraction 0.5: every other seed from the first), so
    any run of consecutive seeds from a partition's start is noisy in the right proportion, and a pure function of
    the seed like the partition itself.
    """
    if not 0.0 <= fraction <= 1.0:
        raise ValueError(f"fraction must be in [0, 1], got {fraction}")
    i = seed - seed_range(partition_of(seed)).start
    return math.ceil((i + 1) * fraction - 1e-9) > math.ceil(i * fraction - 1e-9)


def check_disjoint(seeds_by_partition: dict[str, list[int] | set[int]]) -> None:
    """Raise ValueError if a seed sits in two partitions or outside the range of the partition it is listed under."""
    seen: dict[int, str] = {}
    for p, seeds in seeds_by_partition.items():
        r = seed_range(p)
        for s in seeds:
            if s not in r:
                raise ValueError(f"seed {s} listed under {p} lies outside its range {r.start}..{r.stop - 1}")
            if s in seen and seen[s] != p:
                raise ValueError(f"seed {s} is in both {seen[s]} and {p}")
            seen[s] = p


__all__ = [
    "EVALUATION", "LIBRARY", "PARTITIONS", "POLICY_TRAIN", "RETRIEVER_TRAIN", "SEED_BLOCK", "SEED_MAX", "SEED_RANGES",
    "SeedOutOfRangeError", "TRAINING_PARTITIONS", "VALIDATION", "check_disjoint", "is_noisy", "partition_of",
    "partition_seeds", "seed_range",
]
