"""Simulation throughput: 50 Hz control steps/s with and without the three cameras, render-fast vs as shipped.

    python bench/sim_bench.py [--steps N] [--shipped-steps M] [--sweep] [--cores 1] [--json] [--out results/sim_bench.json]

One process, pinned to one CPU by default (``--cores 0`` leaves the affinity alone; llvmpipe's render threads share
the pinned CPUs). Measures
  (a) full control steps/s (10 physics substeps + three cameras at the default EnvConfig sizes + observation),
      render-fast scene, a fixed small sinusoid action (no expert);
  (b) physics-only control steps/s (EnvConfig(render=False));
  (c) the same two for the model as shipped (SceneConfig(render_fast=False)), and the ratios;
  frames/s per camera for both models, a breakdown of the full step (physics / render / rest), and how many pixels a
  4 cm cube covers in the overhead view (segmentation rendering + the cube's corners projected with the camera
  intrinsics) over several episode seeds. ``--sweep`` also measures candidate camera sizes / visual_faces settings.
The machine may be shared: the load average before and after is recorded, and rates are given both overall and as
the median of chunks.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
os.environ.setdefault("MUJOCO_GL", "egl")  # before mujoco is imported

import mujoco  # noqa: E402
import numpy as np  # noqa: E402
from tqdm import tqdm  # noqa: E402

from sim import EnvConfig, make_env  # noqa: E402
from sim.constants import CAMERAS  # noqa: E402
from sim.scene import SceneConfig  # noqa: E402

TASK = "SingleArmGrasp"  # one free 4 cm cube: the coverage probe uses it
CUBE_GEOM, CUBE_HALF = "cube_geom", 0.02
TARGET_STEPS_PER_S = 50.0
MIN_CUBE_PX = 6.0


# --- helpers -----------------------------------------------------------------------------------------------------
def machine() -> dict:
    cpu = platform.processor()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {
        "nproc": os.cpu_count(),
        "pinned_to_cpus": sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None,
        "cpu_model": cpu,
        "platform": platform.platform(),
        "python": platform.python_version(),
        "mujoco": mujoco.__version__,
        "MUJOCO_GL": os.environ.get("MUJOCO_GL"),
        "LP_NUM_THREADS": os.environ.get("LP_NUM_THREADS"),
    }


def git_commit() -> dict:
    def run(*args):
        try:
            return subprocess.run(["git", *args], cwd=ROOT, capture_output=True, text=True, check=True).stdout.strip()
        except (OSError, subprocess.CalledProcessError):
            return None

    return {"commit": run("rev-parse", "HEAD"), "dirty": bool(run("status", "--porcelain", "--untracked-files=no"))}


def action_at(env, t: int) -> np.ndarray:
    """Neutral pose plus a small sinusoid on every arm joint: the arms move, nothing is grasped."""
    a = env.neutral_action()
    phase = 2 * np.pi * t / 100.0
    for base in (0, 7):
        a[base : base + 6] += 0.15 * np.sin(phase + np.arange(6))
    return a


def timed_steps(env, n: int, desc: str, chunk: int = 10) -> dict:
    """Run n control steps; rates overall and per chunk (median robust against a shared machine)."""
    env.reset(seed=0)
    env.step(action_at(env, 0))  # warm up (first frame, lazy allocations)
    times = []
    cpu0 = time.process_time()
    for t in tqdm(range(n), desc=desc, unit="step", leave=False, file=sys.stderr):
        t0 = time.perf_counter()
        env.step(action_at(env, t + 1))
        times.append(time.perf_counter() - t0)
    cpu = time.process_time() - cpu0  # all threads of this process (llvmpipe renders on its own threads)
    chunks = [sum(times[i : i + chunk]) / len(times[i : i + chunk]) for i in range(0, len(times), chunk)]
    return {
        "steps": n,
        "steps_per_s": n / sum(times),
        "median_chunk_steps_per_s": 1.0 / statistics.median(chunks),
        "best_chunk_steps_per_s": 1.0 / min(chunks),
        "ms_per_step": 1e3 * sum(times) / n,
        "cpu_ms_per_step": 1e3 * cpu / n,
        "steps_per_cpu_s": n / cpu if cpu > 0 else None,
    }


def camera_fps(env, n: int, desc: str) -> dict:
    """Frames/s of each camera alone (update_scene + render + read back), at its configured size."""
    r = env._renderer  # the env's own MultiCameraRenderer: same settings as in observations
    out = {}
    for key, cam in r._cams.items():
        rend = r._renderers[r._sizes[key]]
        rend.update_scene(env.data, camera=cam, scene_option=r._option)
        rend.render()
        t0 = time.perf_counter()
        for _ in tqdm(range(n), desc=f"{desc} {key}", unit="frame", leave=False, file=sys.stderr):
            rend.update_scene(env.data, camera=cam, scene_option=r._option)
            rend.render()
        out[key] = {"size_wh": list(r._sizes[key]), "frames_per_s": n / (time.perf_counter() - t0)}
    return out


def physics_ms(env, n: int) -> float:
    """10 substeps (one control step) of mj_step alone."""
    env.reset(seed=0)
    t0 = time.perf_counter()
    for t in range(n):
        for _ in range(10):
            mujoco.mj_step(env.model, env.data)
    return 1e3 * (time.perf_counter() - t0) / n


def cube_coverage(env, seeds=range(12)) -> dict:
    """Pixels a 4 cm cube covers in the overhead view: segmentation count and projected extent of its corners."""
    m, d = env.model, env.data
    w, h = env.config.camera_sizes["overhead"]
    cam = m.camera(CAMERAS["overhead"]).id
    gid = m.geom(CUBE_GEOM).id
    seg = mujoco.Renderer(m, height=h, width=w)
    seg.enable_segmentation_rendering()
    opt = env._renderer._option if env._renderer else mujoco.MjvOption()
    f = 0.5 * h / np.tan(np.deg2rad(m.cam_fovy[cam]) / 2)  # focal length [px]
    corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * CUBE_HALF
    px_counts, widths, heights = [], [], []
    for s in seeds:
        env.reset(seed=s)
        seg.update_scene(d, camera=cam, scene_option=opt)
        ids = seg.render()
        px_counts.append(int(np.sum((ids[..., 0] == gid) & (ids[..., 1] == mujoco.mjtObj.mjOBJ_GEOM))))
        world = d.geom_xpos[gid] + corners @ d.geom_xmat[gid].reshape(3, 3).T
        rc = (world - d.cam_xpos[cam]) @ d.cam_xmat[cam].reshape(3, 3)  # camera frame: x right, y up, looks along -z
        u = w / 2 + f * rc[:, 0] / -rc[:, 2]
        v = h / 2 - f * rc[:, 1] / -rc[:, 2]
        widths.append(float(u.max() - u.min()))
        heights.append(float(v.max() - v.min()))
    seg.close()
    side = np.sqrt(px_counts)
    return {
        "overhead_size_wh": [w, h],
        "overhead_fovy_deg": float(m.cam_fovy[cam]),
        "seeds": len(px_counts),
        "segmentation_pixels": {"min": min(px_counts), "median": float(np.median(px_counts)), "max": max(px_counts)},
        "segmentation_side_px": {"min": float(side.min()), "median": float(np.median(side))},
        "projected_extent_px": {
            "width_min": min(widths), "width_median": float(np.median(widths)),
            "height_min": min(heights), "height_median": float(np.median(heights)),
        },
    }


def measure_model(label: str, scene: SceneConfig, camera_sizes: dict, n_full: int, n_phys: int, n_frames: int) -> dict:
    sizes = {k: tuple(v) for k, v in camera_sizes.items()}
    full_env = make_env(TASK, EnvConfig(scene=scene, camera_sizes=sizes))
    phys_env = make_env(TASK, EnvConfig(scene=scene, camera_sizes=sizes, render=False))
    try:
        out = {
            "full": timed_steps(full_env, n_full, f"{label} full"),
            "physics_only": timed_steps(phys_env, n_phys, f"{label} physics"),
            "cameras": camera_fps(full_env, n_frames, f"{label} frames"),
            "mj_step_x10_ms": physics_ms(phys_env, n_phys),
        }
        m = full_env.model
        out["visual_triangles"] = int(sum(
            m.mesh_facenum[m.geom_dataid[g]] for g in range(m.ngeom)
            if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH and m.geom_group[g] == 2
        ))
        render_ms = sum(1e3 / c["frames_per_s"] for c in out["cameras"].values())
        full_ms = out["full"]["ms_per_step"]
        phys_ms = out["physics_only"]["ms_per_step"]
        out["breakdown_ms_per_step"] = {
            "full": full_ms,
            "render_3_cameras": render_ms,
            "physics_and_task (render=False step)": phys_ms,
            "of which mj_step x10": out["mj_step_x10_ms"],
            "rest (image copies, obs, python)": max(0.0, full_ms - render_ms - phys_ms),
        }
        if label == "render_fast":
            out["cube_coverage"] = cube_coverage(full_env)
        return out
    finally:
        full_env.close()
        phys_env.close()


def sweep(n: int, rounds: int = 5) -> list[dict]:
    """Candidate settings for >= 50 full steps/s with the cube still >= ~6 px across.

    All candidates are built first and then measured round-robin (``rounds`` blocks of ``n // rounds`` steps each), so
    that load from other processes on a shared machine hits them alike; the median block rate is reported.
    """
    default = EnvConfig().camera_sizes
    wr = {"wrist_left": (80, 60), "wrist_right": (80, 60)}
    candidates = [
        ("default", default, 1500, None),
        ("visual_faces=800", default, 800, None),
        ("visual_faces=400", default, 400, None),
        ("wrists 80x60", {**default, **wr}, 1500, None),
        ("wrists 64x48", {**default, "wrist_left": (64, 48), "wrist_right": (64, 48)}, 1500, None),
        ("all 128x96 (one GL context)", {k: (128, 96) for k in default}, 1500, None),
        ("all 96x72 (one GL context)", {k: (96, 72) for k in default}, 1500, None),
        ("overhead 160x120", {**default, "overhead": (160, 120)}, 1500, None),
        ("overhead 160x120, visual_faces=800", {**default, "overhead": (160, 120)}, 800, None),
        ("overhead 160x120, visual_faces=400", {**default, "overhead": (160, 120)}, 400, None),
        ("overhead 128x96 fovy 42, visual_faces=800", default, 800, 42.0),
    ]
    envs = []
    for name, sizes, faces, fovy in tqdm(candidates, desc="sweep: build", unit="config", file=sys.stderr):
        scene = SceneConfig(visual_faces=faces) if fovy is None else SceneConfig(visual_faces=faces, overhead_fovy=fovy)
        envs.append(make_env(TASK, EnvConfig(scene=scene, camera_sizes=sizes)))
    per_block = max(5, n // rounds)
    blocks: list[list[dict]] = [[] for _ in envs]
    try:
        for r in tqdm(range(rounds), desc="sweep: rounds", unit="round", file=sys.stderr):
            for i, env in enumerate(envs):
                blocks[i].append(timed_steps(env, per_block, f"sweep {candidates[i][0]}", chunk=per_block))
        rows = []
        for (name, sizes, faces, _), env, bl in zip(candidates, envs, blocks):
            cov = cube_coverage(env, seeds=range(8))
            m = env.model
            rows.append({
                "name": name, "camera_sizes_wh": {k: list(v) for k, v in sizes.items()}, "visual_faces": faces,
                "visual_triangles": int(sum(
                    m.mesh_facenum[m.geom_dataid[g]] for g in range(m.ngeom)
                    if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH and m.geom_group[g] == 2
                )),
                "overhead_fovy_deg": cov["overhead_fovy_deg"],
                "steps_per_s": statistics.median(b["steps_per_s"] for b in bl),
                "steps_per_s_range": [min(b["steps_per_s"] for b in bl), max(b["steps_per_s"] for b in bl)],
                "steps_per_cpu_s": statistics.median(b["steps_per_cpu_s"] for b in bl),
                "cube_side_px_min": cov["segmentation_side_px"]["min"],
                "cube_side_px_median": cov["segmentation_side_px"]["median"],
                "cube_extent_px_min": min(cov["projected_extent_px"]["width_min"], cov["projected_extent_px"]["height_min"]),
            })
    finally:
        for env in envs:
            env.close()
    return rows


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--steps", type=int, default=300, help="control steps for the render-fast and physics-only runs")
    p.add_argument("--shipped-steps", type=int, default=3, help="full steps on the shipped model (~10 s each)")
    p.add_argument("--frames", type=int, default=100, help="frames per camera for frames/s (shipped: --shipped-steps)")
    p.add_argument("--sweep", action="store_true", help="also measure candidate camera sizes / visual_faces")
    p.add_argument("--cores", type=int, default=1,
                   help="pin this process (and llvmpipe's render threads) to this many CPUs; 0: leave as is")
    p.add_argument("--json", action="store_true", help="print the results as JSON on stdout")
    p.add_argument("--out", type=Path, default=ROOT / "results" / "sim_bench.json")
    args = p.parse_args(argv)

    if args.cores and hasattr(os, "sched_setaffinity"):
        cpus = sorted(os.sched_getaffinity(0))
        # The last CPUs: the first ones tend to carry the interrupts and other work on a small machine.
        os.sched_setaffinity(0, set(cpus[-args.cores :]))
    load_before = os.getloadavg()
    t0 = time.time()
    sizes = EnvConfig().camera_sizes
    fast = measure_model("render_fast", SceneConfig(render_fast=True), sizes, args.steps, args.steps, args.frames)
    shipped = measure_model("shipped", SceneConfig(render_fast=False), sizes, args.shipped_steps, args.steps,
                            max(1, args.shipped_steps))
    result = {
        "benchmark": "sim_bench",
        "command": " ".join([Path(sys.executable).name, *sys.argv]) if argv is None else f"sim_bench {' '.join(argv)}",
        "git": git_commit(),
        "machine": machine(),
        "date": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "task": TASK,
        "action": "neutral pose + 0.15 rad sinusoid on every arm joint (no expert)",
        "control_hz": 50, "substeps": 10,
        "camera_sizes_wh": {k: list(v) for k, v in sizes.items()},
        "render_fast": fast,
        "shipped": shipped,
        "ratios": {
            "full_fast_over_shipped": fast["full"]["steps_per_s"] / shipped["full"]["steps_per_s"],
            "physics_fast_over_shipped": fast["physics_only"]["steps_per_s"] / shipped["physics_only"]["steps_per_s"],
            "fast_full_over_fast_physics": fast["full"]["steps_per_s"] / fast["physics_only"]["steps_per_s"],
        },
        "target": {
            "full_steps_per_s": TARGET_STEPS_PER_S,
            "met": fast["full"]["steps_per_s"] >= TARGET_STEPS_PER_S,
            "met_median_chunk": fast["full"]["median_chunk_steps_per_s"] >= TARGET_STEPS_PER_S,
            "cube_min_side_px": MIN_CUBE_PX,
        },
    }
    if args.sweep:
        result["sweep"] = sweep(max(50, args.steps))
    result["load_average_1min"] = {"before": load_before[0], "after": os.getloadavg()[0]}
    result["wall_s"] = time.time() - t0

    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        f, s = fast, shipped
        print(f"render-fast: full {f['full']['steps_per_s']:.1f} steps/s (median chunk "
              f"{f['full']['median_chunk_steps_per_s']:.1f}, {f['full']['steps_per_cpu_s']:.1f} per CPU-s), "
              f"physics-only {f['physics_only']['steps_per_s']:.0f} steps/s")
        print(f"shipped:     full {s['full']['steps_per_s']:.3f} steps/s, physics-only "
              f"{s['physics_only']['steps_per_s']:.0f} steps/s")
        print("frames/s:", {k: round(v["frames_per_s"], 1) for k, v in f["cameras"].items()}, "(fast)",
              {k: round(v["frames_per_s"], 2) for k, v in s["cameras"].items()}, "(shipped)")
        print("breakdown (fast, ms/step):", {k: round(v, 2) for k, v in f["breakdown_ms_per_step"].items()})
        cov = f["cube_coverage"]
        print(f"4 cm cube in overhead {cov['overhead_size_wh']}: side {cov['segmentation_side_px']['min']:.1f}.."
              f"{cov['segmentation_side_px']['median']:.1f} px (min..median), projected extent >= "
              f"{cov['projected_extent_px']['width_min']:.1f} px")
        for row in result.get("sweep", []):
            lo, hi = row["steps_per_s_range"]
            print(f"  sweep {row['name']:<40} {row['steps_per_s']:6.1f} steps/s [{lo:5.1f}..{hi:5.1f}] "
                  f"({row['steps_per_cpu_s']:5.1f} per CPU-s), {row['visual_triangles']} vis tris, "
                  f"cube side >= {row['cube_side_px_min']:.1f} px, extent >= {row['cube_extent_px_min']:.1f} px")
        print(f"load average {result['load_average_1min']}; wrote {args.out}")
    return result


if __name__ == "__main__":
    main()
