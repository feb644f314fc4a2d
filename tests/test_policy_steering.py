"""The task-space steering check: a chunk that copies the recorded one steers with slope 1, one that always makes
the average motion with slope ~0, one that goes half way with slope ~0.5; forward kinematics matches the simulator."""

from __future__ import annotations

import numpy as np
import pytest

from models.policy.steering import steering
from sim.env import NEUTRAL_ARM, NEUTRAL_GRIPPER
from sim.kinematics import GripperFK


@pytest.fixture(scope="module")
def fk():
    return GripperFK()


def _windows(n=40, seed=0):
    rng = np.random.default_rng(seed)
    home = np.concatenate([NEUTRAL_ARM, [NEUTRAL_GRIPPER], NEUTRAL_ARM, [NEUTRAL_GRIPPER]])
    proprio = home + rng.normal(0, 0.05, (n, 14))
    delta = np.zeros((n, 14))
    delta[:, :6] = rng.normal(0, 0.12, (n, 6))  # the left arm moves, the right one stays
    return proprio, proprio + delta


def test_forward_kinematics_matches_the_simulator(fk):
    from sim.env import AlohaEnv
    from sim.tasks import make_task

    env = AlohaEnv(make_task("SingleArmGrasp"))
    try:
        obs = env.reset(3)
        assert np.allclose(fk(obs.proprio), obs.gripper_pos, atol=1e-5)
    finally:
        env.close()
    with pytest.raises(ValueError, match="14"):
        fk(np.zeros(7))


def test_slopes_tell_copying_from_average_motion(fk):
    proprio, recorded = _windows()
    exact = steering(proprio, recorded, recorded, fk)
    for a in ("x", "y", "z"):
        assert exact[a]["slope"] == pytest.approx(1.0) and exact[a]["corr"] == pytest.approx(1.0)
    assert max(exact["mean_abs_error_cm"]) < 1e-6
    average = proprio + (recorded - proprio).mean(0)
    flat = steering(proprio, average, recorded, fk)
    assert all(abs(flat[a]["slope"]) < 0.2 for a in ("x", "y")), flat
    half = steering(proprio, proprio + 0.5 * (recorded - proprio), recorded, fk)
    assert all(0.4 < half[a]["slope"] < 0.6 for a in ("x", "y", "z")), half
    assert steering(proprio[:0], proprio[:0], proprio[:0], fk) == {"n": 0}
