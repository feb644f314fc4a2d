"""The policy's one vocabulary and its prompt: what the transformer reads and writes.

Vocabulary (``PromptVocab``): ``ActionVocab``'s specials and its number tokens "0".."bins-1" (one token per number,
so a chunk of k steps is exactly k × 14 tokens), then the prompt's own markers (``<mask>``, ``<img>``, ``<demo>``,
``<query>``, ``<task>``, ``<sub>``, ``<state>``, ``<act>``), then instruction words (lower-cased ``[a-z]+`` words of
the training instructions and the task templates; any other word is ``<unk>``).

A prompt with N_e demos (0..max_context) ::

    <bos> write the query action chunk as numbers
    <demo> <sub> {subtask words} <img>×V <state> {14 proprio numbers} <act> {k×14 action numbers} <sep>   (N_e times)
    <query> <task> {global words} <sub> {subtask words} <img>×V <state> {14 proprio numbers} [<last> {14 numbers}] <act>
    {k×14 target numbers}                                                                 (training only; generated)

``<last>``: the query's last sent action, written in the chunk's frame and bins (``PolicyConfig.use_last_action``).
``<img>`` placeholders are where the image tower's V = n_cam × tokens_per_image visual tokens of that window go,
windows in prompt order (demos, then the query).
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field

import numpy as np

from models.policy.action_frame import check_frame, gripper_positions, rest_action, to_model
from models.policy.action_reference import residual_levels
from models.normalization import Bounds
from models.text_actions import ActionVocab, TextActionCodec, TextActionConfig

MARKERS = ("<mask>", "<img>", "<demo>", "<query>", "<task>", "<sub>", "<state>", "<act>", "<last>")
HEADER = "write the query action chunk as numbers"
_WORD = re.compile(r"[a-z]+")


def words(text: str) -> list[str]:
    """Lower-cased alphabetic words of an instruction ("Grasp the red cube." → ["grasp", "the", "red", "cube"])."""
    return _WORD.findall(text.lower())


class PromptVocab(ActionVocab):
    """``ActionVocab`` + prompt markers + instruction words. ``word_list`` is saved with a checkpoint."""

    def __init__(self, config: TextActionConfig, word_list=(), last_marker: bool = True):
        """``last_marker``: hold ``<last>`` (policies that read the last sent action; checkpoints from before it
        existed rebuild their vocabulary without it)."""
        base = set(map(str, range(config.bins)))
        markers = MARKERS if last_marker else tuple(m for m in MARKERS if m != "<last>")
        wl = sorted({w for w in (*words(HEADER), *word_list) if w not in base and w not in MARKERS})
        super().__init__(config, extra=(*markers, *wl))
        self.word_list = wl  # sorted: the same list rebuilds the same ids
        self.mask_id, self.img_id, self.demo_id, self.query_id, self.task_id, self.sub_id, self.state_id, \
            self.act_id = (self.ids[m] for m in MARKERS[:8])
        self.last_id = self.ids.get("<last>")
        self.bins = config.bins

    @classmethod
    def from_instructions(cls, config: TextActionConfig, instructions, last_marker: bool = True) -> "PromptVocab":
        return cls(config, sorted({w for s in instructions for w in words(s)}), last_marker)

    def unknown_words(self, texts) -> list[str]:
        """The words of ``texts`` this vocabulary lacks (``word_ids`` reads them as [UNK]), sorted."""
        return sorted({w for text in texts for w in words(str(text))} - set(self.word_list))

    def word_ids(self, text: str) -> list[int]:
        return [self.ids.get(w, self.unk_id) for w in words(text)]

    def number_ids(self, levels) -> list[int]:
        levels = np.asarray(levels, np.int64).ravel()
        if levels.size and (levels.min() < 0 or levels.max() >= self.bins):
            raise ValueError(f"levels must be in 0..{self.bins - 1}")
        return (levels + self.number_offset).tolist()

    def levels(self, ids) -> np.ndarray:
        """Number-token ids → levels (raises on any non-number id)."""
        a = np.asarray(ids, np.int64) - self.number_offset
        if a.size and (a.min() < 0 or a.max() >= self.bins):
            raise ValueError("ids hold a token that is not a number")
        return a


@dataclass
class Window:
    """One window of a prompt (a demo, or the query) in model units.

    Args:
        subtask_instruction: the fine-grained instruction.
        proprio: (14,) proprio at the window start [joint units].
        images: camera → (h, w, 3) uint8 at the tower's size (``modeling_vision.prepare_image``).
        actions: (k, 14) the chunk [joint units, absolute]; None for the query at inference.
        origin: (14,) the proprio the chunk is written relative to in the "relative" frame (None: ``proprio``;
            training sets it to the true proprio when ``proprio`` carries input noise).
        last_action: (14,) the action the robot was last sent (None: none yet; the query reads it as the rest
            command, ``rest_action``).
        goal: (2, 3) both grippers' positions when the window's subtask ends [m] (training targets of a policy
            with ``goal_tokens``).
    """

    subtask_instruction: str
    proprio: np.ndarray
    images: dict[str, np.ndarray]
    actions: np.ndarray | None = None
    origin: np.ndarray | None = None
    last_action: np.ndarray | None = None
    goal: np.ndarray | None = None

    @property
    def anchor(self) -> np.ndarray:
        return self.proprio if self.origin is None else self.origin


@dataclass
class Prompt:
    """Token ids of one prompt. ``target_start``: index of the first target token (== len(ids) at inference)."""

    ids: np.ndarray  # (T,) int64
    target_start: int
    n_windows: int
    n_targets: int = 0
    windows: list[Window] = field(default_factory=list, repr=False)


class PromptBuilder:
    """Windows → token ids, with one codec (binning) and one vocabulary."""

    def __init__(self, vocab: PromptVocab, codec: TextActionCodec, visual_tokens_per_window: int,
                 block_size: int, max_context: int, action_frame: str = "absolute", relative_to: str = "input",
                 use_last_action: bool = False, goal_bounds: tuple | None = None, goal_frame: str = "absolute",
                 residual_bounds: Bounds | None = None):
        self.vocab, self.codec = vocab, codec
        # action_reference "demo": the box the residual to the nearest demo is binned over; None: the chunk is
        # always written in the action frame
        self.residual_bounds = residual_bounds
        self.action_frame = check_frame(action_frame)
        self.relative_to = relative_to  # "input": a window's proprio as the model reads it; "true": Window.anchor
        self.use_last_action = use_last_action
        # goal tokens: (low (3,), high (3,)) [m] the 6 goal numbers are binned over; None: no goal tokens
        self.goal_bounds = None if goal_bounds is None else tuple(np.asarray(b, np.float64) for b in goal_bounds)
        self.n_goal = 0 if goal_bounds is None else 6
        self.goal_frame = goal_frame  # "absolute" | "gripper": goal minus the gripper's current position
        self.v = visual_tokens_per_window
        self.block_size, self.max_context = block_size, max_context
        self.k = codec.config.chunk_len
        self._header = [vocab.bos_id] + vocab.word_ids(HEADER)

    def _window_ids(self, w: Window, query: bool = False) -> list[int]:
        vc = self.vocab
        ids = ([vc.sub_id] + vc.word_ids(w.subtask_instruction) + [vc.img_id] * self.v
               + [vc.state_id] + vc.number_ids(self.codec.to_bins(w.proprio, "proprio")))
        if query and self.use_last_action:
            last = rest_action(w.anchor) if w.last_action is None else np.asarray(w.last_action, np.float64)
            if last.shape != (self.codec.config.dims,) or not np.all(np.isfinite(last)):
                raise ValueError(f"last_action must be {self.codec.config.dims} finite numbers, got {last.shape}")
            ids += [vc.last_id] + self.action_ids(np.repeat(last[None], self.k, 0), self._origin(w))[: len(last)]
        return ids + [vc.act_id]

    def _origin(self, w: Window) -> np.ndarray:
        return w.proprio if self.relative_to == "input" else w.anchor

    def action_ids(self, actions: np.ndarray, origin: np.ndarray | None = None) -> list[int]:
        """Token ids of an absolute chunk, written in the builder's action frame (``origin``: the window's
        anchor proprio, needed in the relative frame)."""
        a = np.asarray(actions)
        if a.shape[0] < self.k or a.shape[1:] != (self.codec.config.dims,):
            raise ValueError(f"actions must be (>= {self.k}, {self.codec.config.dims}), got {a.shape}")
        if self.action_frame != "absolute":
            if origin is None:
                raise ValueError(f"the {self.action_frame!r} action frame needs the window's proprio")
            a = to_model(a[: self.k], origin, self.action_frame)
        return self.vocab.number_ids(self.codec.to_bins(a[: self.k]))

    def reference(self, demos) -> np.ndarray | None:
        """The absolute (k, dims) chunk the query's chunk is written relative to: the last demo's, for a policy with
        ``action_reference="demo"`` and at least one demo; else None (the chunk is written in the action frame)."""
        if self.residual_bounds is None or not len(demos):
            return None
        return np.asarray(demos[-1].actions, np.float64)[: self.k]

    def target_action_ids(self, actions, origin, reference) -> list[int]:
        """Token ids of the query's absolute chunk: its residual to ``reference`` (``reference``) or in the frame."""
        if reference is None:
            return self.action_ids(actions, origin)
        a = np.asarray(actions, np.float64)[: self.k]
        if a.shape != reference.shape:
            raise ValueError(f"the chunk {a.shape} and its reference {reference.shape} differ in shape")
        return self.vocab.number_ids(residual_levels(a - reference, self.residual_bounds, self.codec.config.bins))

    def goal_ids(self, goal, origin=None) -> list[int]:
        """Token ids of a (2, 3) goal; ``origin`` (14,): the window's proprio, needed in the "gripper" goal frame."""
        lo, hi = self.goal_bounds
        g = np.asarray(goal, np.float64).reshape(2, 3)
        if self.goal_frame == "gripper":
            g = g - gripper_positions(origin)
        u = np.clip((g - lo) / (hi - lo), 0.0, 1.0)
        return self.vocab.number_ids(np.rint(u * (self.codec.config.bins - 1)).astype(np.int64))

    def goal_from_levels(self, levels, origin=None) -> np.ndarray:
        """6 generated levels → (2, 3) gripper positions [m] (robot base frame; ``origin``: the window's proprio,
        needed in the "gripper" goal frame)."""
        lo, hi = self.goal_bounds
        u = np.asarray(levels, np.float64).reshape(2, 3) / (self.codec.config.bins - 1)
        g = lo + u * (hi - lo)
        return g + gripper_positions(origin) if self.goal_frame == "gripper" else g

    def build(self, global_instruction: str, query: Window, demos: list[Window], with_target: bool) -> Prompt:
        """Token ids for ``demos`` (in order) then ``query``; ``with_target`` appends the query's chunk (training)."""
        if len(demos) > self.max_context:
            raise ValueError(f"{len(demos)} demos; this policy takes at most {self.max_context}")
        vc = self.vocab
        ids = list(self._header)
        for d in demos:
            if d.actions is None:
                raise ValueError("a demo window needs its actions")
            ids += [vc.demo_id] + self._window_ids(d) + self.action_ids(d.actions, self._origin(d)) + [vc.sep_id]
        ids += [vc.query_id, vc.task_id] + vc.word_ids(global_instruction) + self._window_ids(query, query=True)
        target_start = len(ids)
        n_targets = 0
        if with_target:
            if query.actions is None:
                raise ValueError("with_target needs the query's actions")
            if self.n_goal:
                if query.goal is None:
                    raise ValueError("this policy writes goal tokens: the training query needs its goal")
                ids += self.goal_ids(query.goal, self._origin(query))
            ids += self.target_action_ids(query.actions, self._origin(query), self.reference(demos))
            n_targets = self.n_goal + self.k * self.codec.config.dims
        total = len(ids) + (0 if with_target else self.n_goal + self.k * self.codec.config.dims)
        if total > self.block_size:
            raise ValueError(f"prompt of {total} tokens (with its chunk) exceeds block_size {self.block_size}; "
                             f"use fewer demos or shorter instructions")
        return Prompt(np.asarray(ids, np.int64), target_start, len(demos) + 1, n_targets, [*demos, query])


__all__ = ["HEADER", "MARKERS", "Prompt", "PromptBuilder", "PromptVocab", "Window", "words"]
