"""Configuration of the visual completion detector (``DetectorConfig``), its training (``DetectorTrainConfig``) and
the hysteresis that turns its probabilities into subtask advances (``GateConfig``).

    config = DetectorConfig()          # what `icivla planner train` trains
    config = DetectorConfig.baby()     # trains on CPU in seconds (tests)
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields

CAMERAS = ("overhead", "wrist_left", "wrist_right")
PROPRIO_DIM = 14
TEXT_MODELS = ("minilm", "none")


@dataclass
class DetectorConfig:
    """p(the current subtask is complete | images, proprio, the subtask's instruction).

    A probability of completion, not phase progress in [0, 1]: the tracker's decision is binary (advance or not),
    and completion is a visible change of state at the boundary (the cube is above the table, the drawer is open),
    whereas progress inside a span is ill-defined where the robot waits or re-tries and is not visible in one frame.

    Args:
        cameras: image keys read (the env's and the library's camera names).
        image_sizes: camera → (width, height) [px] the images are resized to (area filter). Small, because
            training must fit minutes on two shared cores: the overhead at 64x48 still shows a 4 cm cube ~3 px
            across, the wrists at 40x30 show the gripper and what it holds.
        conv_channels: channels of the three conv layers of each camera's CNN (5x5, 3x3, 3x3, all stride 2).
        keypoints: spatial-softmax keypoints per camera (expected (x, y) of each feature map: *where* things are).
        text_model: "minilm": the frozen all-MiniLM-L6-v2 vector of the subtask instruction (so a subtask first
            seen in a teleoperated library episode still gets a meaningful code); "none": only the word bag (tests
            that should not load MiniLM).
        word_buckets: hashed bag-of-words table of the subtask instruction. MiniLM scores "open the drawer" vs
            "close the drawer" 0.91 (shared/NOTES.md); a learned per-word embedding separates the verbs.
        word_dim: width of a word embedding.
        text_dim / proprio_dim: widths of the text and proprio towers.
        hidden: width of the fusion MLP.
        dropout: in the fusion MLP.
        seed: initialisation seed.
    """

    cameras: tuple[str, ...] = CAMERAS
    image_sizes: dict[str, tuple[int, int]] = field(default_factory=lambda: {
        "overhead": (64, 48), "wrist_left": (40, 30), "wrist_right": (40, 30)})
    conv_channels: tuple[int, int, int] = (8, 16, 16)
    keypoints: int = 8
    text_model: str = "minilm"
    word_buckets: int = 512
    word_dim: int = 32
    text_dim: int = 64
    proprio_dim: int = 64
    hidden: int = 128
    dropout: float = 0.1
    seed: int = 0

    def __post_init__(self):
        self.cameras = tuple(self.cameras)
        self.conv_channels = tuple(int(c) for c in self.conv_channels)
        self.image_sizes = {k: tuple(int(x) for x in v) for k, v in dict(self.image_sizes).items()}
        if not self.cameras or len(set(self.cameras)) != len(self.cameras):
            raise ValueError(f"cameras must be non-empty and distinct, got {self.cameras}")
        missing = [c for c in self.cameras if c not in self.image_sizes]
        if missing:
            raise ValueError(f"image_sizes has no size for cameras {missing}")
        for cam, (w, h) in self.image_sizes.items():
            if not (16 <= w <= 512 and 16 <= h <= 512):
                raise ValueError(f"image size of {cam!r} {(w, h)} out of range 16..512 px")
        if len(self.conv_channels) != 3 or min(self.conv_channels) < 1:
            raise ValueError(f"conv_channels must be 3 positive ints, got {self.conv_channels}")
        if self.text_model not in TEXT_MODELS:
            raise ValueError(f"text_model must be one of {TEXT_MODELS}, got {self.text_model!r}")
        for name in ("keypoints", "word_buckets", "word_dim", "text_dim", "proprio_dim", "hidden"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if not 0.0 <= self.dropout < 1.0:
            raise ValueError(f"dropout must be in [0, 1), got {self.dropout}")

    @classmethod
    def baby(cls, **kw) -> "DetectorConfig":
        """A detector that trains in seconds on CPU (tests): tiny images, few channels, no MiniLM."""
        base = dict(image_sizes={"overhead": (32, 24), "wrist_left": (24, 18), "wrist_right": (24, 18)},
                    conv_channels=(8, 8, 8), keypoints=4, text_model="none", word_buckets=128, word_dim=16,
                    text_dim=16, proprio_dim=16, hidden=32, dropout=0.0)
        return cls(**{**base, **kw})

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "DetectorConfig":
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"unknown DetectorConfig keys {unknown}")
        return cls(**d)


@dataclass
class DetectorTrainConfig:
    """Args:
    steps: optimiser steps (the run stops earlier at ``max_minutes``).
    batch_size: samples a step.
    lr / weight_decay: AdamW.
    eval_every: steps between validation passes (the best validation loss's weights are kept).
    max_minutes: wall-clock cap of the training loop.
    shift_px: random image shift (pad + crop) [px], as augmentation.
    proprio_noise: std of Gaussian noise on the normalised proprio, as augmentation.
    threads: torch threads. 1 by default: on two cores shared with other jobs, 2 threads ran ~30x slower
        per step than 1 (spinning workers).
    seed: data order and augmentation seed.
    """

    steps: int = 2000
    batch_size: int = 32
    lr: float = 2e-3
    weight_decay: float = 1e-4
    eval_every: int = 250
    max_minutes: float = 9.0
    shift_px: int = 2
    proprio_noise: float = 0.05
    threads: int = 1
    seed: int = 0

    def __post_init__(self):
        if self.steps < 1 or self.batch_size < 1 or self.eval_every < 1:
            raise ValueError("steps, batch_size and eval_every must be >= 1")
        if self.lr <= 0 or self.weight_decay < 0 or self.max_minutes <= 0:
            raise ValueError("lr and max_minutes must be > 0, weight_decay >= 0")
        if self.shift_px < 0 or self.proprio_noise < 0 or self.threads < 1:
            raise ValueError("shift_px and proprio_noise must be >= 0, threads >= 1")

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass
class GateConfig:
    """When a detector's probabilities advance the subtask (hysteresis).

    Args:
        threshold: p(complete) must be above this ...
        consecutive: ... at this many evaluations in a row (one noisy frame does not advance) ...
        min_dwell: ... and the subtask must have lasted this many control steps (no advance right after one).
        every: control steps between evaluations. 5 = 10 Hz: the rate the training frames were recorded at (the
            recorded cameras refresh every 5th control step) and the policy's chunk rate.
        fall_back: > 0: the tracker also asks whether the *previous* subtask is still complete and goes back to it
            once p(previous complete) is below this at ``fall_back_consecutive`` evaluations in a row, after
            ``min_dwell`` steps (a cube that slipped out during the lift sends the robot back to the grasp; after
            the last subtask the last one is checked the same way). 0: off, the subtask only ever advances.
        fall_back_consecutive: see ``fall_back`` (a step back costs a subtask's work: slower to trigger).
    """

    threshold: float = 0.5
    consecutive: int = 2
    min_dwell: int = 10
    every: int = 5
    fall_back: float = 0.0
    fall_back_consecutive: int = 3

    def __post_init__(self):
        if not 0.0 < self.threshold < 1.0:
            raise ValueError(f"threshold must be in (0, 1), got {self.threshold}")
        if not 0.0 <= self.fall_back < self.threshold:
            raise ValueError(f"fall_back must be in [0, threshold), got {self.fall_back}")
        if self.consecutive < 1 or self.min_dwell < 0 or self.every < 1 or self.fall_back_consecutive < 1:
            raise ValueError("consecutive, fall_back_consecutive and every must be >= 1, min_dwell >= 0")

    def to_dict(self) -> dict:
        return asdict(self)


__all__ = ["CAMERAS", "DetectorConfig", "DetectorTrainConfig", "GateConfig", "PROPRIO_DIM", "TEXT_MODELS"]
