"""Teleop update rate: how many IK-driven control ticks per second the machine sustains.

    python bench/teleop_bench.py [--ticks N] [--task T] [--cores K] [--json] [--out results/teleop_bench.json]

One run measures, with both arms following moving targets (circles of 6 cm at 0.5 Hz, the left also turning its
wrist, so every tick has real IK work):
  (a) the full tick: ``TeleopController.step`` (one bounded reference step + one mink solve for both arms) + the 50 Hz
      control step (10 physics substeps) + rendering the three cameras at the default ``EnvConfig`` sizes;
  (b) IK only: ``TeleopController.step`` alone, against the same moving targets;
and the per-part breakdown of (a) (IK / physics / render) with median and p95 tick times. The target is ≥ 20 ticks/s
for (a). ``--cores`` pins the process to the first K CPUs (0: leave the affinity alone, the default); the load
average before and after is recorded because the machine may be shared. Results go to ``results/teleop_bench.json``
with provenance (``app.commands.provenance.write_result``).
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
os.environ.setdefault("MUJOCO_GL", "egl")  # before mujoco is imported

import numpy as np  # noqa: E402
from tqdm import tqdm  # noqa: E402

from sim import EnvConfig, make_env  # noqa: E402
from sim.constants import ARMS, CONTROL_HZ  # noqa: E402
from sim.teleop import TeleopController  # noqa: E402

TARGET_HZ = 20.0
RADIUS, FREQ = 0.06, 0.5  # [m], [Hz] of the target circles


def moving_targets(ctl: TeleopController, home: dict, t: int) -> None:
    phase = 2 * np.pi * FREQ * t / CONTROL_HZ
    for k, arm in enumerate(ARMS):
        pos, rot = home[arm]
        offset = RADIUS * np.array([np.cos(phase + k * np.pi) - 1.0, np.sin(phase + k * np.pi), -0.5])
        yaw = 0.4 * np.sin(phase) if arm == "left" else None
        if yaw is None:
            ctl.set_target(arm, pos + offset, rot=rot)
        else:
            c, s = np.cos(yaw), np.sin(yaw)
            ctl.set_target(arm, pos + offset, rot=np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]) @ rot)


def stats(times: list[float]) -> dict:
    a = np.asarray(times)
    return {"n": len(a), "hz": float(len(a) / a.sum()), "median_ms": float(np.median(a) * 1e3),
            "p95_ms": float(np.percentile(a, 95) * 1e3), "max_ms": float(a.max() * 1e3)}


def bench_full(env, ctl, home, n: int) -> dict:
    parts = {"ik": [], "physics": [], "render": []}
    ticks, clamped, track = [], 0, []
    env.config.render = False  # env.step then skips rendering; the three cameras are rendered (and timed) below
    try:
        for t in tqdm(range(n), desc="full tick (IK + physics + 3 cameras)", leave=False, disable=None):
            t0 = time.perf_counter()
            moving_targets(ctl, home, t)
            action = ctl.step(env.state)
            t1 = time.perf_counter()
            env.step(action)
            t2 = time.perf_counter()
            env.render()
            t3 = time.perf_counter()
            parts["ik"].append(t1 - t0)
            parts["physics"].append(t2 - t1)
            parts["render"].append(t3 - t2)
            ticks.append(t3 - t0)
            clamped += any(ctl.status[a].clamped for a in ARMS)
            track.append([np.linalg.norm(env.state.gripper_pos(a) - ctl.targets[a][0]) for a in ARMS])
    finally:
        env.config.render = True
    out = stats(ticks)
    out["breakdown_ms"] = {k: float(np.mean(v) * 1e3) for k, v in parts.items()}
    out["ticks_with_a_clamped_arm"] = clamped
    track = np.asarray(track)  # (n, 2) measured gripper → moving target [m]: servo lag + the bounded reference
    out["tracking_error_m"] = {
        a: {"median": float(np.median(track[:, i])), "p95": float(np.percentile(track[:, i], 95))}
        for i, a in enumerate(ARMS)}
    return out


def bench_ik_only(env, ctl, home, n: int) -> dict:
    ticks = []
    for t in tqdm(range(n), desc="IK only", leave=False, disable=None):
        t0 = time.perf_counter()
        moving_targets(ctl, home, t)
        ctl.step(env.state)
        ticks.append(time.perf_counter() - t0)
    return stats(ticks)


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--ticks", type=int, default=500, help="ticks per measurement (after 20 warm-up ticks)")
    ap.add_argument("--task", default="SingleArmGrasp")
    ap.add_argument("--cores", type=int, default=0, help="pin to the first K CPUs (0: no pinning)")
    ap.add_argument("--json", action="store_true", help="print the result as one JSON object last")
    ap.add_argument("--out", default=str(ROOT / "results" / "teleop_bench.json"))
    args = ap.parse_args(argv)
    if args.cores and hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, set(sorted(os.sched_getaffinity(0))[: args.cores]))
    load_before = os.getloadavg()

    cfg = EnvConfig()
    env = make_env(args.task, cfg)
    env.reset(seed=0)
    ctl = TeleopController(env.model)
    ctl.reset(env.state)
    home = {a: (env.state.gripper_pos(a), env.state.gripper_mat(a)) for a in ARMS}
    for t in range(20):  # warm-up: renderer contexts, first QP solves
        moving_targets(ctl, home, t)
        env.step(ctl.step(env.state))
    full = bench_full(env, ctl, home, args.ticks)
    ik = bench_ik_only(env, ctl, home, args.ticks)
    env.close()

    result = {
        "task": args.task, "ticks": args.ticks, "camera_sizes": {k: list(v) for k, v in cfg.camera_sizes.items()},
        "control_hz": CONTROL_HZ, "target_hz": TARGET_HZ,
        "full_tick": full, "ik_only": ik,
        "full_tick_meets_target": full["hz"] >= TARGET_HZ,
        "pinned_to_cpus": sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None,
        "loadavg_before": list(load_before), "loadavg_after": list(os.getloadavg()),
        "MUJOCO_GL": os.environ.get("MUJOCO_GL"),
    }
    from app.commands.provenance import write_result

    write_result(args.out, result)
    print(f"full tick (IK + physics + 3 cameras): {full['hz']:.1f} ticks/s (median {full['median_ms']:.1f} ms, "
          f"p95 {full['p95_ms']:.1f} ms; IK {full['breakdown_ms']['ik']:.1f} / physics "
          f"{full['breakdown_ms']['physics']:.1f} / render {full['breakdown_ms']['render']:.1f} ms)")
    print(f"IK only: {ik['hz']:.0f} ticks/s (median {ik['median_ms']:.2f} ms, p95 {ik['p95_ms']:.2f} ms)")
    print(f"target {TARGET_HZ:.0f} Hz: {'met' if result['full_tick_meets_target'] else 'NOT met'} → {args.out}")
    if args.json:
        print(json.dumps(result, default=float))
    return result


if __name__ == "__main__":
    main()
