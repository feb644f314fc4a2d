"""``PolicyConfig``: the text-action policy's image tower, transformer, prompt and Target Action Masking settings.

    cfg = PolicyConfig()            # default: ~1.0 M parameters, meant for <= 45 min on 2 cores (train.TrainConfig's
                                    # 2400 steps measured 2026-12-20 at 1 thread beside another training: no-context
                                    # 889 s; full, ~4x longer prompts, 3511 s — over the budget)
    cfg = PolicyConfig.baby()       # tiny: trains in seconds, for tests
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

from models.policy.action_frame import check_frame
from models.policy.action_reference import check_reference
from models.text_actions import TextActionConfig

CAMERAS = ("overhead", "wrist_left", "wrist_right")


@dataclass
class PolicyConfig:
    """Args:
    text: how a chunk is written (k steps, chunk rate r, bins). k=8, r=5, 256 bins: one chunk is 112 number tokens,
        each one token of the word-level vocabulary. Must use the library's chunk rate; k may be shorter than the
        library's windows (the first k steps are used).
    cameras: image keys, in the order their visual tokens appear in each window (main camera first).
    image_sizes: camera -> (width, height) [px] the tower reads; frames are resized (area filter) once, in the
        training cache and at inference. The overhead camera keeps 128x96 of its 160x120 so a 4 cm cube stays
        ~5 px wide (NOTES: resolution and framing mattered more than model size); wrists 64x48.
    vision_channels: conv widths of each camera's CNN.
    vision_strides: their strides (missing entries: 1). (2, 2, 1): a 128x96 image gives 32x24 keypoint maps, a cell
        ~4 cm of table; (2, 1, 1) halves the cell for a finer cube position at ~3x the CNN's cost.
    tokens_per_image: visual tokens per camera image. Each is a linear map of a group of spatial-softmax keypoints,
        so the model reads *where* features are (NOTES: 2 keypoint tokens per image lifted a pick from 2/20 to 9/20).
    keypoints_per_token: spatial-softmax keypoints per visual token (each keypoint gives x, y and its peak height).
    n_layer, n_head, n_embd: decoder-only transformer size (NOTES: d128 x 4 layers ~16-22k tok/s training on 2 cores).
    block_size: longest sequence [tokens]; 5 demos + query of the default prompt is ~800 tokens.
    dropout: residual/attention dropout during training.
    max_context: the most retrieved demos a prompt may hold (inference accepts 0..max_context).
    mask_ratio_max: Target Action Masking: per sample the masked share of the query's target action tokens is drawn
        uniformly from [0, mask_ratio_max] ...
    p_unmasked: ... except that this fraction of samples is not masked at all. 0.4 / 0.1 are VLA-0's values
        (configs/vla0.yaml ``action_mask_aug_per: 0.4``; 10% unmasked in its model code): the corruption is strong
        enough that a target token cannot be predicted by continuing the exact target prefix (the shortcut that lets
        a model copy a demo's numbers or its own previous step), while 10% clean samples and >= 60% intact
        prefix tokens keep training close to inference, where nothing is masked.
    mask_targets: False switches masking off (the naive-ICL and no-context variants).
    proprio_noise: std of Gaussian noise on the query's proprio input during training [rad for joints, opening for
        grippers / 4]. NOTES: +-0.04 rad stopped the model from following the proprio path while ignoring images.
        The target chunk stays anchored at the true proprio (the label does not move with the noise). Default 0:
        with relative chunks and the last action in the input, every row of results/policy_experiments.md was
        trained without it (0.04 gave 0/12 against 1/12 without, within noise).
    action_frame: "relative" (arm joints written relative to the window's proprio, grippers absolute),
        "absolute" (joint targets) or "ee" (gripper-site poses relative to the measured ones, turned back into
        joint targets by IK); see ``action_frame.py`` for why.
    relative_to: in the relative frame, which proprio a training chunk is written relative to when the input
        carries ``proprio_noise``: "input" (what the model reads: the label becomes the correction back to the
        expert's targets from where the noisy reading says the arm is, consistent with its input) or "true" (the
        recorded proprio: the model cannot know it, so the noise lands on its targets). Same at inference (no noise).
    goal_tokens: before its chunk the model writes where both grippers will be when the current subtask ends
        (6 numbers: left xyz, right xyz in the robot base frame, binned over the training range) — a spatial
        "thought" supervised by the demonstrations themselves (no simulator state: the episodes' own gripper
        positions), so that *where the cube is* gets a direct training signal instead of one filtered through
        inverse kinematics. The runtime executes only the chunk; the goal is returned with it.
    goal_frame: "absolute" (goal tokens are the positions themselves) or "gripper" (each gripper's goal minus where
        that gripper is now, by forward kinematics of the window's proprio — in the "ee" action frame the chunk's
        position slots are the same kind of number, so the chunk can copy from the goal instead of computing it).
    augment_shift: training only: every image is shifted by up to this many px (edges replicated); 0 = off.
    use_last_action: the query also reads the action the robot was last sent, written like its chunk (arm joints
        relative to the proprio, in the action bins): under position control a target leads the measured joints by
        a lag that grows with speed, which one proprio reading cannot show. Measured on validation episodes: the
        first label of a chunk is 0.027 rad from the proprio but 0.006 rad from the previous action, and without
        this input the model's first label was off by 0.010 rad.
    number_init: "fourier" starts the number tokens' embeddings (tied to the output head) as sines/cosines of
        their level, so the model begins knowing that 137 lies between 136 and 138; "random" as every other token.
    number_embedding: "token" (every number level a free embedding, like any word) or "value": each level's
        embedding — input and, tied, output head — is its free vector plus a learned linear map of fixed sines and
        cosines of the level, for the whole training (``number_init="fourier"`` only starts there). The model then
        reads proprio and previous actions as values and its head scores neighbouring levels alike: what a
        pretrained language model's number tokens bring to VLA-0. Still the ordinary tied next-token head.
    anchor_positions: every prompt ends at the block's last position (positions count back from the chunk's last
        token), so the query and its chunk see the same position embeddings whatever N_e. Without it (positions
        from 0) the query moved by ~170 tokens per demo: the targets of N_e = 0..5 trained six different position
        ranges, and the full variant learned far slower than no-context in the same steps (results/policy_eval.md).
    action_reference: "none" (the chunk is written in ``action_frame``) or "demo": with at least one retrieved demo
        in the prompt the chunk is written as its difference from the last (nearest) demo's chunk in absolute joint
        targets, so that copying the demo is writing zeros; without demos as "none". See ``action_reference.py``.
    Checkpoints saved before these fields existed load as "absolute", unanchored and without the last action.
    """

    text: TextActionConfig = field(default_factory=TextActionConfig)
    cameras: tuple[str, ...] = CAMERAS
    image_sizes: dict[str, tuple[int, int]] = field(default_factory=lambda: {
        "overhead": (128, 96), "wrist_left": (64, 48), "wrist_right": (64, 48)})
    vision_channels: tuple[int, ...] = (16, 32, 32)
    vision_strides: tuple[int, ...] = (2, 2, 1)
    tokens_per_image: int = 2
    keypoints_per_token: int = 8
    n_layer: int = 4
    n_head: int = 4
    n_embd: int = 128
    block_size: int = 1024
    dropout: float = 0.0
    max_context: int = 5
    mask_ratio_max: float = 0.4
    p_unmasked: float = 0.1
    mask_targets: bool = True
    proprio_noise: float = 0.0
    action_frame: str = "relative"
    relative_to: str = "true"
    anchor_positions: bool = True
    number_init: str = "random"
    number_embedding: str = "token"
    use_last_action: bool = True
    augment_shift: int = 0
    goal_tokens: bool = False
    goal_frame: str = "absolute"
    action_reference: str = "none"

    def __post_init__(self):
        if isinstance(self.text, dict):
            self.text = TextActionConfig(**self.text)
        self.cameras = tuple(self.cameras)
        self.vision_channels = tuple(self.vision_channels)
        self.vision_strides = tuple(int(s) for s in self.vision_strides)
        if any(s < 1 for s in self.vision_strides):
            raise ValueError(f"vision_strides must be >= 1, got {self.vision_strides}")
        self.image_sizes = {k: tuple(v) for k, v in self.image_sizes.items()}
        if not self.cameras:
            raise ValueError("cameras must name at least one camera")
        missing = [c for c in self.cameras if c not in self.image_sizes]
        if missing:
            raise ValueError(f"image_sizes has no size for cameras {missing}")
        for cam, (w, h) in self.image_sizes.items():
            if w < 8 or h < 8:
                raise ValueError(f"image_sizes[{cam!r}] = {(w, h)}: at least 8x8 px")
        if not self.vision_channels:
            raise ValueError("vision_channels must not be empty")
        if self.tokens_per_image < 1 or self.keypoints_per_token < 1:
            raise ValueError("tokens_per_image and keypoints_per_token must be >= 1")
        if self.n_embd % self.n_head:
            raise ValueError(f"n_embd ({self.n_embd}) must be divisible by n_head ({self.n_head})")
        if not 0.0 <= self.dropout < 1.0:
            raise ValueError(f"dropout must be in [0, 1), got {self.dropout}")
        if not 0 <= self.max_context <= 16:
            raise ValueError(f"max_context must be in 0..16, got {self.max_context}")
        if not 0.0 <= self.mask_ratio_max < 1.0:
            raise ValueError(f"mask_ratio_max must be in [0, 1), got {self.mask_ratio_max}")
        if not 0.0 <= self.p_unmasked <= 1.0:
            raise ValueError(f"p_unmasked must be in [0, 1], got {self.p_unmasked}")
        check_frame(self.action_frame)
        check_reference(self.action_reference)
        if self.number_init not in ("random", "fourier"):
            raise ValueError(f"number_init must be 'random' or 'fourier', got {self.number_init!r}")
        if self.number_embedding not in ("token", "value"):
            raise ValueError(f"number_embedding must be 'token' or 'value', got {self.number_embedding!r}")
        if self.goal_frame not in ("absolute", "gripper"):
            raise ValueError(f"goal_frame must be 'absolute' or 'gripper', got {self.goal_frame!r}")
        if self.relative_to not in ("input", "true"):
            raise ValueError(f"relative_to must be 'input' or 'true', got {self.relative_to!r}")
        if self.augment_shift < 0:
            raise ValueError(f"augment_shift must be >= 0, got {self.augment_shift}")
        if self.proprio_noise < 0:
            raise ValueError(f"proprio_noise must be >= 0, got {self.proprio_noise}")
        if self.block_size < self.text.numbers_per_chunk + 64:
            raise ValueError(f"block_size {self.block_size} cannot hold one chunk "
                             f"({self.text.numbers_per_chunk} numbers) and a query")

    @property
    def visual_tokens_per_window(self) -> int:
        return len(self.cameras) * self.tokens_per_image

    @classmethod
    def baby(cls) -> "PolicyConfig":
        """A model that trains in seconds on one core: 2-step chunks of 32 bins, tiny images and a d32 transformer."""
        return cls(text=TextActionConfig(bins=32, chunk_len=2, chunk_rate=5), image_sizes={
            "overhead": (32, 24), "wrist_left": (16, 12), "wrist_right": (16, 12)}, vision_channels=(8, 8),
            tokens_per_image=1, keypoints_per_token=4, n_layer=2, n_head=2, n_embd=32, block_size=384,
            max_context=3)

    @classmethod
    def named(cls, name: str) -> "PolicyConfig":
        makers = {"baby": cls.baby, "default": cls}
        if name not in makers:
            raise ValueError(f"policy config must be one of {sorted(makers)}, got {name!r}")
        return makers[name]()

    def to_dict(self) -> dict:
        d = asdict(self)
        d["image_sizes"] = {k: list(v) for k, v in self.image_sizes.items()}
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "PolicyConfig":
        known = set(cls.__dataclass_fields__)
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"unknown PolicyConfig fields {unknown}")
        d = {"action_frame": "absolute", "anchor_positions": False, "use_last_action": False} | d
        if isinstance(d.get("image_sizes"), dict):
            d["image_sizes"] = {k: tuple(v) for k, v in d["image_sizes"].items()}
        return cls(**d)


__all__ = ["CAMERAS", "PolicyConfig"]
