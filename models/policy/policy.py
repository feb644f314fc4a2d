"""``TextActionPolicy``: the infer/reset contract (openpi's ``BasePolicy``) around a ``TextActionVLM``.

    policy = TextActionPolicy.from_checkpoint("runs/full/checkpoint")
    policy.reset()                                                   # a new episode
    out = policy.infer({"images": {"overhead": img, "wrist_left": ..., "wrist_right": ...},
                        "proprio": q,                                # (14,) joint units
                       "last_action": a_prev,                       # (14,) last action sent (None: none yet)
                        "instruction": "pick up the red cube",       # the task's global instruction
                        "subtask_instruction": "grasp the red cube with the right gripper"},
                       demos)                                        # 0..max_context retrieved micro-demos
    out["actions"]     # (k, 14) float32 joint targets [rad; grippers 0..1], every r-th 50 Hz step
    out["text"]        # the generated k×14 integers, as ``TextActionCodec`` writes them
    out["confidence"]  # mean p(chosen token); also confidence_min / confidence_near (see decoding.py)

``demos`` may be ``MicroDemo`` records, ``Library.get_demo(id, images=True)`` dicts or ``prompt.Window``s; images
may be raw arrays or JPEG bytes. Inputs are only what a real robot has: camera images, proprio, instructions and
retrieved demos — never object poses. Parameters never change at inference and masking is off.
"""

from __future__ import annotations

import time
from dataclasses import replace
from typing import Mapping, Sequence

import numpy as np
import torch

from models.policy import checkpoint as ckpt
from models.policy.action_frame import to_robot
from models.policy.action_reference import residual_bounds, residual_values
from models.policy.configuration_policy import PolicyConfig
from models.policy.data import demo_images
from models.policy.decoding import generate_numbers
from models.policy.modeling_policy import TextActionVLM
from models.policy.modeling_vision import prepare_image
from models.policy.observation_keys import OBS_IMAGES, OBS_INSTRUCTION, OBS_LAST_ACTION, OBS_PROPRIO, OBS_SUBTASK
from models.policy.prompt import PromptBuilder, PromptVocab, Window
from models.normalization import NormStats
from models.text_actions import TextActionCodec



def window_from_demo(demo, cfg: PolicyConfig) -> Window:
    """A retrieved demo (``MicroDemo``, ``Library.get_demo(images=True)`` dict or ``Window``) → a prompt window."""
    if isinstance(demo, Window):
        return demo
    get = (lambda k: demo[k]) if isinstance(demo, Mapping) else (lambda k: getattr(demo, k))
    return Window(get("subtask_instruction"), np.asarray(get("proprio"), np.float64), demo_images(demo, cfg),
                  np.asarray(get("actions"), np.float32))


def query_window(observation: Mapping, cfg: PolicyConfig) -> Window:
    """An observation (images, proprio, instruction, subtask_instruction) → the query window; bad input raises."""
    missing = [k for k in (OBS_IMAGES, OBS_PROPRIO, OBS_INSTRUCTION, OBS_SUBTASK) if k not in observation]
    if missing:
        raise ValueError(f"observation lacks {missing}")
    imgs = observation[OBS_IMAGES]
    absent = [c for c in cfg.cameras if c not in imgs]
    if absent:
        raise ValueError(f"observation images lack cameras {absent} (has {sorted(imgs)})")
    proprio = np.asarray(observation[OBS_PROPRIO], np.float64)
    if proprio.shape != (cfg.text.dims,) or not np.all(np.isfinite(proprio)):
        raise ValueError(f"proprio must be {cfg.text.dims} finite numbers, got shape {proprio.shape}")
    images = {c: prepare_image(imgs[c], cfg.image_sizes[c]) for c in cfg.cameras}
    last = observation.get(OBS_LAST_ACTION)
    if last is not None:
        last = np.asarray(last, np.float64)
        if last.shape != (cfg.text.dims,) or not np.all(np.isfinite(last)):
            raise ValueError(f"last_action must be {cfg.text.dims} finite numbers, got shape {last.shape}")
    return Window(str(observation[OBS_SUBTASK]), proprio, images, last_action=last)


class TextActionPolicy:
    def __init__(self, model: TextActionVLM, cfg: PolicyConfig, vocab: PromptVocab, stats: NormStats,
                 device: str = "cpu"):
        self.model, self.cfg, self.vocab, self.stats = model.to(device).eval(), cfg, vocab, stats
        self.device = device
        self.codec = TextActionCodec(cfg.text, stats)
        self.builder = PromptBuilder(vocab, self.codec, cfg.visual_tokens_per_window, cfg.block_size,
                                     cfg.max_context, cfg.action_frame, cfg.relative_to, cfg.use_last_action,
                                     goal_bounds(stats) if cfg.goal_tokens else None, cfg.goal_frame,
                                     residual_bounds(stats) if cfg.action_reference == "demo" else None)
        self.n_goal = self.builder.n_goal
        self.n_numbers = self.n_goal + cfg.text.numbers_per_chunk
        self.steps = 0

    @property
    def retrieves_every_chunk(self) -> bool:
        """A policy that writes its chunk relative to its nearest demo needs that demo retrieved for the current
        observation, not for the subtask's first chunk (the closed loop reads this: ``RolloutConfig.retrieve``)."""
        return self.cfg.action_reference == "demo"

    # ------------------------------------------------------------------ construction
    @classmethod
    def create(cls, cfg: PolicyConfig, stats: NormStats, instructions, seed: int = 0) -> "TextActionPolicy":
        """A freshly initialised policy whose vocabulary holds the words of ``instructions``."""
        vocab = PromptVocab.from_instructions(cfg.text, instructions, cfg.use_last_action)
        torch.manual_seed(seed)
        return cls(TextActionVLM(cfg, len(vocab), vocab.img_id, vocab.number_offset), cfg, vocab, stats)

    def config_json(self) -> dict:
        return {"policy_config": self.cfg.to_dict(), "vocab_words": self.vocab.word_list,
                "vocab_size": len(self.vocab), "norm_stats": self.stats.to_json()}

    def save(self, path, prov: dict | None = None, train_state: dict | None = None):
        return ckpt.save(path, self.model, self.config_json(), prov or ckpt.provenance(), train_state)

    @classmethod
    def from_checkpoint(cls, path, device: str = "cpu") -> "TextActionPolicy":
        meta = ckpt.read_config(path)
        try:
            cfg = PolicyConfig.from_dict(meta["policy_config"])
            vocab = PromptVocab(cfg.text, meta["vocab_words"], cfg.use_last_action)
            stats = NormStats.from_json(meta["norm_stats"])
        except (KeyError, TypeError, ValueError) as e:
            raise ckpt.CheckpointError(f"{path}/config.json: invalid policy config ({type(e).__name__}: {e})") from None
        if len(vocab) != meta.get("vocab_size"):
            raise ckpt.CheckpointError(f"{path}/config.json: vocabulary rebuilds to {len(vocab)} tokens, "
                                       f"the checkpoint has {meta.get('vocab_size')}")
        model = TextActionVLM(cfg, len(vocab), vocab.img_id, vocab.number_offset)
        ckpt.load_weights(path, model, meta)
        return cls(model, cfg, vocab, stats, device)

    # ------------------------------------------------------------------ the contract
    def reset(self) -> None:
        """Start a new episode (the policy keeps no state between chunks besides a step counter)."""
        self.steps = 0

    def window_from_demo(self, demo) -> Window:
        return window_from_demo(demo, self.cfg)

    def query_window(self, observation: Mapping) -> Window:
        return query_window(observation, self.cfg)

    def prompt_tensors(self, observation: Mapping, demos: Sequence = (), query: Window | None = None,
                       windows: Sequence[Window] | None = None):
        q = query if query is not None else self.query_window(observation)
        windows = [self.window_from_demo(d) for d in demos] if windows is None else list(windows)
        prompt = self.builder.build(str(observation[OBS_INSTRUCTION]), q, windows, with_target=False)
        ids = torch.from_numpy(prompt.ids)[None].to(self.device)
        images = {c: torch.from_numpy(np.ascontiguousarray(
            np.stack([w.images[c] for w in prompt.windows]).transpose(0, 3, 1, 2)))[None].to(self.device)
            for c in self.cfg.cameras}
        return ids, images

    def estimate_goal(self, observation: Mapping) -> np.ndarray:
        """(2, 3) [m, robot base frame] both grippers' positions at the end of the current subtask, as this policy
        writes them in its goal tokens from the observation alone (no demos; only the goal tokens are generated).
        What ``models.policy.goal_warp`` warps a replayed demo towards."""
        if not self.n_goal:
            raise ValueError("this policy writes no goal tokens: it has no goal estimate")
        q = self.query_window(observation)
        ids, images = self.prompt_tensors(observation, query=q, windows=[])
        out = generate_numbers(self.model, ids, images, self.n_numbers, self.vocab.number_offset, self.cfg.text.bins,
                               first=self.n_goal)
        return self.builder.goal_from_levels(out.levels[: self.n_goal], q.proprio)

    def infer(self, observation: Mapping, demos: Sequence = (), goal=None) -> dict:
        """The next chunk. ``goal`` (2, 3) [m, robot base frame], for a policy with goal tokens only: write these
        goal tokens instead of generating them and generate the chunk after them (a diagnostic: does the chunk go
        where it is told? ``icivla policy diagnose`` reports it)."""
        t0 = time.perf_counter()
        q = self.query_window(observation)
        windows = [self.window_from_demo(d) for d in demos]
        ids, images = self.prompt_tensors(observation, query=q, windows=windows)
        g = self.n_goal
        if goal is not None:
            if not g:
                raise ValueError("this policy writes no goal tokens: it cannot be handed a goal")
            forced = torch.tensor([self.builder.goal_ids(goal, q.proprio)], dtype=ids.dtype, device=ids.device)
            ids = torch.cat([ids, forced], dim=1)
            out = generate_numbers(self.model, ids, images, self.cfg.text.numbers_per_chunk, self.vocab.number_offset,
                                   self.cfg.text.bins)
            goal = np.asarray(goal, np.float64).reshape(2, 3)
        else:
            out = generate_numbers(self.model, ids, images, self.n_numbers, self.vocab.number_offset,
                                   self.cfg.text.bins)
            goal = self.builder.goal_from_levels(out.levels[:g], q.proprio) if g else None
            if g:  # the chunk (and its confidence) is what follows the goal tokens
                out = replace(out, levels=out.levels[g:], probs=out.probs[g:], near=out.near[g:])
        result = chunk_result(self.codec, out, len(demos), int(ids.shape[1]), t0, q.proprio, self.cfg.action_frame,
                              self.builder.reference(windows), self.builder.residual_bounds)
        if goal is not None:
            result["goal"] = goal
        self.steps += 1
        return result


def goal_bounds(stats: NormStats) -> tuple[np.ndarray, np.ndarray]:
    """The (low, high) [m] a policy with goal tokens bins gripper positions over (fitted in training, kept in its
    statistics' meta as ``goal_bounds``)."""
    gb = (stats.meta or {}).get("goal_bounds")
    if not gb:
        raise ValueError("a policy with goal_tokens needs goal_bounds in its statistics (fit_goal_bounds)")
    return np.asarray(gb["low"], np.float64), np.asarray(gb["high"], np.float64)


def fit_goal_bounds(stats: NormStats, goals, margin: float = 0.05, proprio=None) -> NormStats:
    """``stats`` with ``meta["goal_bounds"]``: the xyz range of both grippers' subtask-end positions ``goals``
    (N, 2, 3) over the training windows, widened by ``margin`` × the width. With ``proprio`` (N, 14): the range of
    the goals minus the grippers' positions at each window (the "gripper" goal frame)."""
    g = np.asarray(goals, np.float64).reshape(-1, 2, 3)
    if proprio is not None:
        from models.policy.action_frame import gripper_positions

        g = g - gripper_positions(np.asarray(proprio, np.float64))
    g = g.reshape(-1, 3)
    g = g[np.all(np.isfinite(g), axis=1)]
    if not len(g):
        raise ValueError("no finite goals to fit goal bounds on")
    lo, hi = g.min(0), g.max(0)
    pad = margin * np.maximum(hi - lo, 1e-3)
    return NormStats(stats.action, stats.proprio, dict(stats.meta) | {
        "goal_bounds": {"low": (lo - pad).tolist(), "high": (hi + pad).tolist()}})


def chunk_result(codec: TextActionCodec, out, n_context: int, prompt_tokens: int, t0: float,
                 origin=None, frame: str = "absolute", reference=None, residual_bounds=None) -> dict:
    """The ``infer`` answer both backends give: the decoded chunk, its text, confidences and timing.

    ``out`` is a ``DecodeOutput`` of the constrained decoder; ``t0`` the ``perf_counter`` at the start of ``infer``;
    ``origin`` the query's proprio, which a chunk written in the "relative" ``frame`` is added to (``actions`` are
    always absolute joint targets; ``text`` is what the model wrote, in its frame). With ``reference`` (k, dims),
    the text is the residual to it (``action_reference="demo"``), binned over ``residual_bounds``."""
    text = " ".join(map(str, out.levels))
    res = codec.decode_actions(text)
    if not res.exact:  # cannot happen with the constrained decoder; never hand out a silently wrong chunk
        raise RuntimeError(f"constrained decoding produced an inexact chunk: {res}")
    if reference is not None:
        levels = np.asarray(out.levels, np.int64).reshape(np.shape(reference))
        actions = (np.asarray(reference, np.float64)
                   + residual_values(levels, residual_bounds, codec.config.bins)).astype(np.float32)
        frame = "demo"
    else:
        actions = res.actions if frame == "absolute" else to_robot(res.actions, origin, frame)
    return {"actions": actions, "text": text, "action_frame": frame, "confidence": out.confidence,
            "confidence_min": out.confidence_min, "confidence_near": out.confidence_near,
            "n_context": n_context, "prompt_tokens": prompt_tokens,
            "timing": {"prefill_s": out.prefill_s, "decode_s": out.decode_s,
                       "total_s": time.perf_counter() - t0}}


__all__ = ["OBS_IMAGES", "OBS_INSTRUCTION", "OBS_PROPRIO", "OBS_SUBTASK", "TextActionPolicy", "chunk_result",
           "query_window", "window_from_demo"]
