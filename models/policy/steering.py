"""Does a chunk move the gripper where the demonstrator's would? A check in task space, from joint chunks.

Per window, with forward kinematics (``sim.kinematics.GripperFK``): the displacement over one chunk of the gripper that
moves most in the recorded chunk — FK of the chunk's last joint target minus FK of the window's proprio — once for
the decoded chunk and once for the recorded one. Per axis (robot base frame x, y, z) the least-squares slope of
decoded on recorded (1: moves as far as the expert, towards the same place; 0: the same motion whatever the scene)
and their correlation. A policy that descends along the average path without steering to the cube shows slopes near
0 in x and y however small its joint error (results/policy_experiments.md: slopes 0.3-0.6).

    report = steering(proprio, decoded_last, recorded_last)    # (N, 14) each → {"x": {"slope", "corr"}, ...}
"""

from __future__ import annotations

import numpy as np

AXES = ("x", "y", "z")


def displacements(fk, proprio, last) -> np.ndarray:
    """(N, 14) start joints, (N, 14) last targets → (N, 2, 3) per-gripper displacement [m]."""
    return fk.batch(last) - fk.batch(proprio)


def steering(proprio, decoded_last, recorded_last, fk=None) -> dict:
    """Slope and correlation per axis of decoded on recorded displacement of the moving gripper; mean |error| [cm]."""
    if fk is None:
        from sim.kinematics import GripperFK

        fk = GripperFK()
    proprio, dec, rec = (np.asarray(a, np.float64).reshape(-1, 14) for a in (proprio, decoded_last, recorded_last))
    if not len(proprio):
        return {"n": 0}
    d_dec, d_rec = displacements(fk, proprio, dec), displacements(fk, proprio, rec)
    arm = np.linalg.norm(d_rec, axis=-1).argmax(-1)  # the gripper the demonstrator moves most
    rows = np.arange(len(arm))
    p, t = d_dec[rows, arm] * 100, d_rec[rows, arm] * 100  # cm
    out = {"n": int(len(p)), "recorded_std_cm": t.std(0).round(3).tolist(),
           "mean_abs_error_cm": np.abs(p - t).mean(0).round(3).tolist()}
    for a, name in enumerate(AXES):
        var = float(np.var(t[:, a]))
        slope = float(np.cov(t[:, a], p[:, a], bias=True)[0, 1] / var) if var > 1e-12 else None
        corr = float(np.corrcoef(t[:, a], p[:, a])[0, 1]) if var > 1e-12 and np.var(p[:, a]) > 1e-12 else None
        out[name] = {"slope": slope, "corr": corr}
    return out


__all__ = ["AXES", "displacements", "steering"]
