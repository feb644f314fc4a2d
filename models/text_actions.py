"""Text actions in the style of VLA-0: actions and proprioception written as space-separated integer bins.

    stats = NormStats.fit(actions=[ep.actions for ep in train], proprio=[ep.proprio for ep in train])
    codec = TextActionCodec(TextActionConfig(), stats)
    chunk = codec.chunk(ep.actions, t)               # (k, 14): every r-th step from t, padded with the last action
    text = codec.encode_actions(chunk)               # "12 200 37 ... " (k * 14 integers)
    res = codec.decode_actions(generated_text)       # DecodeResult; res.ok is False on unparsable text
    ids = ActionVocab(codec.config).encode(text)     # token ids for a policy (one token per number)

Each dimension is min–max normalised with statistics of the *training* split (``models.normalization.NormStats``,
saved as JSON) and quantised to ``bins`` integer levels 0..bins-1; decoding maps a level back to its exact grid
value, so the round-trip error of an in-range value is at most half a bin width, (max - min) / (2 (bins - 1)) per
dimension.

Decoding is tolerant of what a language model may generate: too few numbers → the last complete action is repeated,
too many → cut at k steps, out-of-range levels → clipped. Text that is not a sequence of integers, or that holds no
complete action, gives ``DecodeResult(ok=False, error=...)`` (``decode_actions_or_raise`` raises
``TextActionDecodeError``), never a silently wrong chunk.

Decision (where this codec lives): the text-action format is a *shared data format*, not the policy's private
concern. The library writes every micro-demo's ``action_text`` with it, the retriever and the policy read the same
text, and a client that only replays or inspects chunks needs it without a model. So this module is a leaf: numpy
only, no torch and no ``backend`` import (it reads the robot's layout from the pure-Python ``sim.constants`` and
the bounds from ``models.normalization``), importable from every layer; ``tests/test_layering.py`` keeps it so.
Its public names — ``TextActionCodec``, ``TextActionConfig``, ``ActionVocab``, ``DecodeResult`` — are imported from
here.
"""

from __future__ import annotations

import re
from dataclasses import asdict, dataclass

import numpy as np

from models.normalization import NormStats
from sim.constants import ACTION_DIM, CONTROL_HZ

_INT = re.compile(r"^[+-]?\d+$")


@dataclass
class TextActionConfig:
    """How a chunk of actions is written as text.

    Args:
        bins: integer levels per dimension (0..bins-1). 256 keeps the quantisation error near 0.005 rad for a
            ~2.5 rad joint range (NOTES: 0..99 moved the gripper ~2 mm, 0..999 ~0.3 mm) and, with the word-level
            vocabulary below, still costs one token per number; as characters it is ≤3 digits.
        chunk_len: k, actions per chunk. 8 steps × 14 dims = 112 numbers: one chunk stays near a hundred tokens
            (a few hundred characters), so 3 demos + the query fit a small CPU model's context.
        chunk_rate: r, take every r-th step of the 50 Hz stream. 5 → 10 Hz labels, so k=8 covers 0.8 s, inside the
            0.5–1 s a chunk should span.
        dims: numbers per action (the 14-dim ALOHA layout).
    """

    bins: int = 256
    chunk_len: int = 8
    chunk_rate: int = 5
    dims: int = ACTION_DIM

    def __post_init__(self):
        if not 2 <= self.bins <= 10_000:
            raise ValueError(f"bins must be in 2..10000, got {self.bins}")
        if self.chunk_len < 1:
            raise ValueError(f"chunk_len must be ≥ 1, got {self.chunk_len}")
        if self.chunk_rate < 1:
            raise ValueError(f"chunk_rate must be ≥ 1, got {self.chunk_rate}")
        if self.dims < 1:
            raise ValueError(f"dims must be ≥ 1, got {self.dims}")

    @property
    def numbers_per_chunk(self) -> int:
        return self.chunk_len * self.dims

    @property
    def span_s(self) -> float:
        """Time the chunk covers [s] (k steps, r control steps apart, at 50 Hz)."""
        return self.chunk_len * self.chunk_rate / CONTROL_HZ


# --- decoding result -------------------------------------------------------------------------------------------------
class TextActionDecodeError(ValueError):
    """Generated text could not be turned into an action chunk (not integers, or no complete action)."""


@dataclass
class DecodeResult:
    """What ``decode_actions`` made of a text.

    Args:
        ok: False when the text is unusable; ``actions`` is then None and ``error`` says why.
        actions: (k, D) decoded chunk.
        n_numbers: integers found in the text.
        padded_steps: steps filled by repeating the last complete action (text too short).
        dropped_numbers: integers ignored: beyond k steps (too long) or an incomplete trailing step.
        clipped: integers outside 0..bins-1 that were clipped.
    """

    ok: bool
    actions: np.ndarray | None = None
    error: str | None = None
    n_numbers: int = 0
    padded_steps: int = 0
    dropped_numbers: int = 0
    clipped: int = 0

    @property
    def exact(self) -> bool:
        """The text was exactly k steps of in-range levels."""
        return self.ok and not (self.padded_steps or self.dropped_numbers or self.clipped)


# --- codec -----------------------------------------------------------------------------------------------------------
class TextActionCodec:
    """Continuous (k, 14) chunks ↔ text of k × 14 integers, with ``NormStats`` from the training split."""

    def __init__(self, config: TextActionConfig, stats: NormStats):
        for key in ("action", "proprio"):
            if len(getattr(stats, key).low) != config.dims:
                raise ValueError(f"stats.{key} has {len(getattr(stats, key).low)} dims, config.dims={config.dims}")
        self.config = config
        self.stats = stats

    # values ↔ levels
    def to_bins(self, x, key: str = "action") -> np.ndarray:
        """(..., D) values → int levels 0..bins-1 (values outside the training range are clipped)."""
        u = getattr(self.stats, key).normalize(x)  # [0, 1], clipped
        return np.rint(u * (self.config.bins - 1)).astype(np.int64)

    def from_bins(self, levels, key: str = "action") -> np.ndarray:
        u = np.asarray(levels, np.float64) / (self.config.bins - 1)
        return getattr(self.stats, key).denormalize(u).astype(np.float32)

    def bin_width(self, key: str = "action") -> np.ndarray:
        """(D,) value step between neighbouring levels (joint dims [rad], gripper dims [opening])."""
        return getattr(self.stats, key).width / (self.config.bins - 1)

    # chunks
    def chunk_indices(self, start: int, length: int) -> np.ndarray:
        """Frames of a chunk starting at ``start`` in an episode of ``length`` frames: start, start+r, …,
        clamped to the last frame (a chunk that runs past the end repeats the last action)."""
        c = self.config
        return np.minimum(start + c.chunk_rate * np.arange(c.chunk_len), length - 1)

    def chunk(self, actions: np.ndarray, start: int) -> np.ndarray:
        """(k, D) chunk of a (T, D) 50 Hz action stream, sampled at the chunk rate from ``start``."""
        if not 0 <= start < len(actions):
            raise IndexError(f"start {start} outside an episode of {len(actions)} frames")
        return np.asarray(actions)[self.chunk_indices(start, len(actions))]

    # text
    def encode_actions(self, chunk: np.ndarray) -> str:
        """(k, D) → "l l l …" (k × D integers, space-separated, row-major)."""
        chunk = np.asarray(chunk)
        if chunk.shape != (self.config.chunk_len, self.config.dims):
            raise ValueError(f"chunk must be {(self.config.chunk_len, self.config.dims)}, got {chunk.shape}")
        return " ".join(map(str, self.to_bins(chunk).ravel()))

    def encode_proprio(self, proprio: np.ndarray) -> str:
        """(D,) state → D space-separated integers (proprio statistics)."""
        proprio = np.asarray(proprio)
        if proprio.shape != (self.config.dims,):
            raise ValueError(f"proprio must be ({self.config.dims},), got {proprio.shape}")
        return " ".join(map(str, self.to_bins(proprio, "proprio")))

    def decode_proprio(self, text: str) -> DecodeResult:
        return self._decode(text, steps=1, key="proprio")

    def decode_actions(self, text: str) -> DecodeResult:
        """Tolerant: pads short text with the last complete action, cuts long text, clips levels; ``ok=False``
        for text that is not whitespace-separated integers or holds fewer than D of them."""
        return self._decode(text, steps=self.config.chunk_len, key="action")

    def decode_actions_or_raise(self, text: str) -> np.ndarray:
        res = self.decode_actions(text)
        if not res.ok:
            raise TextActionDecodeError(res.error)
        return res.actions

    def _decode(self, text: str, steps: int, key: str) -> DecodeResult:
        if not isinstance(text, str):
            return DecodeResult(False, error=f"expected str, got {type(text).__name__}")
        words = text.split()
        bad = [w for w in words if not _INT.match(w)]
        if bad:
            return DecodeResult(False, error=f"not an integer: {bad[0]!r} ({len(bad)} of {len(words)} words)",
                                n_numbers=len(words) - len(bad))
        d, n = self.config.dims, len(words)
        if n < d:
            return DecodeResult(False, error=f"{n} numbers, need at least {d} for one action", n_numbers=n)
        levels = np.array([int(w) for w in words], np.int64)
        complete = min(n // d, steps)
        used = levels[: complete * d].reshape(complete, d)
        clipped = int(np.sum((used < 0) | (used >= self.config.bins)))
        used = np.clip(used, 0, self.config.bins - 1)
        if complete < steps:
            used = np.concatenate([used, np.repeat(used[-1:], steps - complete, axis=0)])
        return DecodeResult(True, self.from_bins(used, key), n_numbers=n, padded_steps=steps - complete,
                            dropped_numbers=n - complete * d, clipped=clipped)


# --- vocabulary --------------------------------------------------------------------------------------------------------
SPECIAL_TOKENS = ("<pad>", "<unk>", "<bos>", "<eos>", "<sep>")


class ActionVocab:
    """Word-level vocabulary: the specials, then "0".."bins-1" (one token per number), then ``extra`` words.

    Pure Python, so the policy needs no tokenizer package; ``to_tokenizers()`` builds the equivalent
    ``tokenizers`` WordLevel tokenizer (whitespace split) when that package is installed.
    """

    def __init__(self, config: TextActionConfig, extra: tuple[str, ...] = ()):
        self.tokens = [*SPECIAL_TOKENS, *map(str, range(config.bins)), *extra]
        if len(set(self.tokens)) != len(self.tokens):
            raise ValueError("extra words repeat a special token or a number")
        self.ids = {t: i for i, t in enumerate(self.tokens)}
        self.pad_id, self.unk_id, self.bos_id, self.eos_id, self.sep_id = (self.ids[t] for t in SPECIAL_TOKENS)
        self.number_offset = len(SPECIAL_TOKENS)  # id of "0"; id of level l is number_offset + l

    def __len__(self) -> int:
        return len(self.tokens)

    def encode(self, text: str) -> list[int]:
        return [self.ids.get(w, self.unk_id) for w in text.split()]

    def decode(self, ids) -> str:
        return " ".join(self.tokens[i] for i in ids if i not in (self.pad_id, self.bos_id, self.eos_id))

    def to_json(self) -> dict:
        return {"type": "WordLevel", "vocab": self.ids, "unk_token": "<unk>", "specials": list(SPECIAL_TOKENS)}

    def to_tokenizers(self):
        """A ``tokenizers.Tokenizer`` with the same ids (raises ImportError without the package)."""
        from tokenizers import Tokenizer, models, pre_tokenizers

        tok = Tokenizer(models.WordLevel(vocab=dict(self.ids), unk_token="<unk>"))
        tok.pre_tokenizer = pre_tokenizers.WhitespaceSplit()
        return tok


def config_dict(config: TextActionConfig) -> dict:
    return asdict(config) | {"numbers_per_chunk": config.numbers_per_chunk, "span_s": config.span_s}


__all__ = [
    "ActionVocab", "DecodeResult", "SPECIAL_TOKENS", "TextActionCodec", "TextActionConfig", "TextActionDecodeError",
    "config_dict",
]
