"""Partition assignment by seed: disjoint fixed ranges, a pure function of the seed, noise schedule."""

from __future__ import annotations

import pytest

from backend.library.generate_config import GenerateConfig
from backend.library.partitions import (
    PARTITIONS,
    SEED_RANGES,
    SeedOutOfRangeError,
    check_disjoint,
    is_noisy,
    partition_of,
    partition_seeds,
    seed_range,
)


def test_ranges_are_fixed_disjoint_and_cover_every_partition():
    assert list(SEED_RANGES) == list(PARTITIONS)
    # Pinned: changing a range would move recorded seeds into another partition.
    assert {p: (r.start, r.stop) for p, r in SEED_RANGES.items()} == {
        "policy_train": (0, 100_000), "retriever_train": (100_000, 200_000), "library": (200_000, 300_000),
        "validation": (300_000, 400_000), "evaluation": (400_000, 500_000)}
    ranges = sorted(SEED_RANGES.values(), key=lambda r: r.start)
    for a, b in zip(ranges, ranges[1:]):
        assert a.stop <= b.start


@pytest.mark.parametrize("partition", PARTITIONS)
def test_partition_of_is_a_pure_function_of_the_seed(partition):
    r = seed_range(partition)
    for s in (r.start, r.start + 1, r.start + 12_345, r.stop - 1):
        assert partition_of(s) == partition
    # Asking for more seeds later only extends the list: no seed changes partition.
    few, many = partition_seeds(partition, 3), partition_seeds(partition, 50)
    assert many[:3] == few and all(partition_of(s) == partition for s in many)
    assert partition_seeds(partition, 2, offset=3) == many[3:5]


def test_seeds_outside_every_range_are_refused():
    for s in (-1, 500_000, 10**9):
        with pytest.raises(SeedOutOfRangeError):
            partition_of(s)
    with pytest.raises(SeedOutOfRangeError):
        partition_seeds("evaluation", 2, offset=len(SEED_RANGES["evaluation"]) - 1)
    with pytest.raises(ValueError):
        seed_range("test")


def test_check_disjoint():
    check_disjoint({"policy_train": [0, 1], "evaluation": [400_000]})
    with pytest.raises(ValueError, match="outside its range"):
        check_disjoint({"policy_train": [0], "library": [5]})  # 5 belongs to policy_train
    with pytest.raises(ValueError, match="outside its range"):
        check_disjoint({"evaluation": [400_000], "validation": [400_000]})


def test_noise_schedule_is_even_and_seed_determined():
    r = seed_range("policy_train")
    assert [is_noisy(s, 0.5) for s in r[:6]] == [True, False, True, False, True, False]
    assert sum(is_noisy(s, 0.3) for s in r[:100]) == 30
    assert not any(is_noisy(s, 0.0) for s in r[:10]) and all(is_noisy(s, 1.0) for s in r[:10])
    lib = seed_range("library")
    assert [is_noisy(s, 0.25) for s in lib[:8]] == [True, False, False, False, True, False, False, False]
    with pytest.raises(ValueError):
        is_noisy(0, 1.5)


def test_evaluation_never_runs_noisy():
    cfg = GenerateConfig.full()
    assert all(not cfg.noisy("evaluation", s) for s in partition_seeds("evaluation", 20))
    assert sum(cfg.noisy("policy_train", s) for s in partition_seeds("policy_train", 20)) == 10
    assert not any(cfg.noisy("validation", s) for s in partition_seeds("validation", 20))
    with pytest.raises(ValueError, match="evaluation"):
        GenerateConfig(noisy_partitions=("policy_train", "evaluation"))
    with pytest.raises(ValueError, match="unknown partitions"):
        GenerateConfig(episodes={"test": 3})
