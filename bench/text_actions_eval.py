"""Text actions on real expert episodes: round-trip error of the binning (joints [rad], gripper [opening], and what
the joint error moves the gripper site [mm] by forward kinematics) and the token cost of one chunk.

    python bench/text_actions_eval.py                   # all tasks → results/text_actions.json

Statistics are fitted on training episodes (seeds 0–3, clean and with joint noise) and the error is measured on
held-out episodes (seeds 200–201) — values outside the training range are clipped, which shows up as errors above
half a bin and as ``clipped_fraction``. The default config is compared with other bin counts and chunk settings.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import sys
import time

import numpy as np

from app.commands.provenance import write_result
from models.normalization import NormStats
from models.text_actions import ActionVocab, TextActionCodec, TextActionConfig, config_dict
from sim.constants import GRIPPER_DIMS, JOINT_DIMS

_ENVS: dict = {}


def _record(job):
    from sim import EnvConfig, make_env
    from sim.experts.runner import NoiseConfig, run_expert

    task, seed, std = job
    env = _ENVS.get(task) or _ENVS.setdefault(task, make_env(task, EnvConfig(render=False)))
    rec = run_expert(env, seed, NoiseConfig(joint_std=std))
    return task, seed, std, rec


def record(jobs, workers):
    if workers <= 1:
        return list(map(_record, jobs))
    with mp.get_context("spawn").Pool(workers) as pool:
        return list(pool.imap_unordered(_record, jobs))


class _Kinematics:
    """Gripper-site positions of joint vectors (both arms) by forward kinematics on the ALOHA model."""

    def __init__(self):
        import mujoco

        from sim import EnvConfig, make_env
        from sim.constants import ARM_JOINTS, ARMS, gripper_site, joint_name

        env = make_env("SingleArmGrasp", EnvConfig(render=False))
        self.mj, self.model = mujoco, env.model
        self.data = mujoco.MjData(self.model)
        self.qadr = [np.array([self.model.jnt_qposadr[self.model.joint(joint_name(a, j)).id] for j in ARM_JOINTS])
                     for a in ARMS]
        self.site = [self.model.site(gripper_site(a)).id for a in ARMS]

    def sites(self, actions: np.ndarray) -> np.ndarray:
        """(N, 14) → (N, 2, 3) [m]."""
        out = np.zeros((len(actions), 2, 3))
        for n, a in enumerate(actions):
            self.data.qpos[self.qadr[0]] = a[0:6]
            self.data.qpos[self.qadr[1]] = a[7:13]
            self.mj.mj_kinematics(self.model, self.data)
            out[n] = [self.data.site_xpos[s] for s in self.site]
        return out


def _errors(codec: TextActionCodec, arrays, key: str, fk: _Kinematics | None = None) -> dict:
    """Quantisation error of values inside the training range (≤ half a bin by construction) and, apart, what
    clipping does to values outside it."""
    x = np.concatenate(arrays)
    back = codec.from_bins(codec.to_bins(x, key), key)
    err = np.abs(back - x)
    b = getattr(codec.stats, key)
    outside = (x < b.low) | (x > b.high)
    half = codec.bin_width(key) / 2
    j, g = list(JOINT_DIMS), list(GRIPPER_DIMS)
    ej, eg = np.where(outside, np.nan, err)[:, j], np.where(outside, np.nan, err)[:, g]
    out = {
        "values": int(x.size),
        "in_range_joint_rad": {"max": float(np.nanmax(ej)), "mean": float(np.nanmean(ej)),
                               "p99": float(np.nanquantile(ej, 0.99)), "half_bin_max": float(half[j].max()),
                               "half_bin_mean": float(half[j].mean())},
        "in_range_gripper_opening": {"max": float(np.nanmax(eg)), "mean": float(np.nanmean(eg)),
                                     "half_bin": float(half[g].max())},
        "all_joint_rad": {"max": float(err[:, j].max()), "mean": float(err[:, j].mean()),
                          "p99": float(np.quantile(err[:, j], 0.99))},
        "within_half_bin_fraction": float(np.mean(err <= half + 1e-6)),
        "outside_training_range_fraction": float(outside.mean()),
        "outside_by_dim": {int(d): {"fraction": float(outside[:, d].mean()),
                                    "max_excess": float(np.maximum(x[:, d] - b.high[d], b.low[d] - x[:, d]).max())}
                           for d in range(x.shape[1]) if outside[:, d].any()},
    }
    if fk is not None:
        idx = np.arange(0, len(x), 10)
        d = np.linalg.norm(fk.sites(back[idx]) - fk.sites(x[idx]), axis=-1) * 1000  # (n, 2) [mm]
        rows_in = ~outside[idx].any(axis=1)
        out["gripper_site_mm"] = {
            "in_range": {"mean": float(d[rows_in].mean()), "p99": float(np.quantile(d[rows_in], 0.99)),
                         "max": float(d[rows_in].max()), "samples": int(rows_in.sum() * 2)},
            "all": {"mean": float(d.mean()), "p99": float(np.quantile(d, 0.99)), "max": float(d.max()),
                    "samples": int(d.size)},
        }
    return out


def _tokens(codec: TextActionCodec, episodes) -> dict:
    vocab = ActionVocab(codec.config)
    chars, words, ids, unk = [], [], [], 0
    for a in episodes:
        for t in range(0, len(a), 5):
            text = codec.encode_actions(codec.chunk(a, t))
            chars.append(len(text))
            words.append(len(text.split()))
            enc = vocab.encode(text)
            ids.append(len(enc))
            unk += enc.count(vocab.unk_id)
    return {"chunks": len(chars), "characters_mean": float(np.mean(chars)), "characters_max": int(np.max(chars)),
            "whitespace_tokens": int(np.max(words)), "word_level_tokens": int(np.max(ids)),
            "word_level_tokens_with_bos_eos": int(np.max(ids)) + 2, "vocab_size": len(vocab), "unknown_tokens": unk,
            "proprio_tokens": codec.config.dims}


def main(argv=None) -> int:
    from sim.tasks import REGISTRY

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--tasks", nargs="*", default=list(REGISTRY))
    ap.add_argument("--train-seeds", type=int, default=4)
    ap.add_argument("--test-seeds", type=int, default=2)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", default="results/text_actions.json")
    args = ap.parse_args(argv)
    t0 = time.time()
    jobs = [(t, s, std) for t in args.tasks for std in (0.0, 0.02) for s in range(args.train_seeds)]
    jobs += [(t, 200 + s, std) for t in args.tasks for std in (0.0, 0.02) for s in range(args.test_seeds)]
    recs = [r for r in record(jobs, args.workers) if r[3].success]
    train = [r for _, s, _, r in recs if s < 200]
    test = [r for _, s, _, r in recs if s >= 200]
    stats = NormStats.fit([r.actions for r in train], [r.proprio for r in train],
                          meta={"episodes": len(train), "tasks": args.tasks})
    fk = _Kinematics()
    default = TextActionConfig()
    sweep = [default, TextActionConfig(bins=100), TextActionConfig(bins=1000),
             TextActionConfig(chunk_len=10, chunk_rate=5), TextActionConfig(chunk_len=5, chunk_rate=10)]
    rows = []
    for cfg in sweep:
        codec = TextActionCodec(cfg, stats)
        rows.append({"config": config_dict(cfg), "held_out": _errors(codec, [r.actions for r in test], "action", fk),
                     "tokens": _tokens(codec, [r.actions for r in test])})
    codec = TextActionCodec(default, stats)
    result = {
        "chosen": config_dict(default),
        "tokenizer": "word-level: <pad> <unk> <bos> <eos> <sep> + '0'..'bins-1' (models.text_actions.ActionVocab, pure "
                     "Python; to_tokenizers() builds the same tokenizers.WordLevel when that package is installed)",
        "actions": {"train": _errors(codec, [r.actions for r in train], "action"),
                    "held_out": _errors(codec, [r.actions for r in test], "action", fk)},
        "proprio": {"held_out": _errors(codec, [r.proprio for r in test], "proprio")},
        "tokens_per_chunk": _tokens(codec, [r.actions for r in test]),
        "sweep": rows,
        "stats": stats.to_json(),
        "setup": {"tasks": args.tasks, "train_episodes": len(train), "held_out_episodes": len(test),
                  "train_seeds": list(range(args.train_seeds)), "held_out_seeds": [200 + s for s in range(args.test_seeds)],
                  "joint_std": [0.0, 0.02], "failed_expert_episodes": len(jobs) - len(recs),
                  "wall_s": round(time.time() - t0, 1)},
    }
    write_result(args.out, result)
    h, tk = result["actions"]["held_out"], result["tokens_per_chunk"]
    j = h["in_range_joint_rad"]
    print(f"bins {default.bins}, k {default.chunk_len}, rate {default.chunk_rate} ({default.span_s:.1f} s): held-out "
          f"in-range joint error max {j['max']:.4f} rad mean {j['mean']:.4f} (half bin ≤ {j['half_bin_max']:.4f}), "
          f"gripper site mean {h['gripper_site_mm']['in_range']['mean']:.2f} mm; "
          f"{h['outside_training_range_fraction']:.2%} of values outside the training range (all-values joint max "
          f"{h['all_joint_rad']['max']:.3f} rad); {tk['word_level_tokens']} tokens / {tk['characters_mean']:.0f} "
          f"characters a chunk → {args.out}")
    for r in rows:
        c, e = r["config"], r["held_out"]
        print(f"  bins {c['bins']:4d} k {c['chunk_len']:2d} r {c['chunk_rate']:2d}: in-range joint max "
              f"{e['in_range_joint_rad']['max']:.4f} mean {e['in_range_joint_rad']['mean']:.4f} rad, site mean "
              f"{e['gripper_site_mm']['in_range']['mean']:.2f} mm, {r['tokens']['word_level_tokens']} tokens, "
              f"{r['tokens']['characters_mean']:.0f} chars")
    return 0


if __name__ == "__main__":
    sys.exit(main())
