"""Which policies the workbench serves: ``PolicyChoice`` (a policy, its context source, a line saying what it is) and
``load_policies`` (a learned checkpoint if given, else nearest-neighbour replay over the library, which needs no
training).

    choices = load_policies("data", policy_dir="runs/full/checkpoint", retriever_dir="data/retriever/full")
    [c.name for c in choices]          # ["learned", "nn-replay"]: the first one is the default
    choices[0].describe()              # "learned text-action policy (checkpoint …) · contexts: RD-Encoder (…)"
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path

log = logging.getLogger(__name__)

NN_REPLAY, LEARNED = "nn-replay", "learned"


@dataclass
class PolicyChoice:
    """Args:
    name: what a run asks for ("learned", "nn-replay", ...).
    policy: ``reset()`` + ``infer(observation, demos)`` (``Rollout``'s contract).
    context: the context source (None: the policy takes no retrieved demos).
    description: one line for the UI and the API.
    learned: a trained checkpoint (False: no learning, e.g. nearest-neighbour replay).
    pool: the ``WindowCache`` the references come from (their subtask instructions are read from it).
    audit: for a policy without context, a source of references shown to the operator only (``Rollout``'s
        ``audit``), None: none.
    """

    name: str
    policy: object
    context: object | None
    description: str
    learned: bool
    pool: object | None = None
    audit: object | None = None
    _demo_info: dict | None = field(default=None, repr=False)

    def describe(self) -> str:
        return self.description

    def unknown_words(self, instructions, ignore=()) -> list[str]:
        """Words of ``instructions`` (e.g. a plan's subtasks) a learned policy's vocabulary lacks — it read them as
        [UNK] all its training, so it was not trained on that task — leaving out the words of ``ignore`` (a plan's
        slot values: colours and arms, which the scene decides). Empty for policies without a vocabulary."""
        vocab = getattr(self.policy, "vocab", None)
        if vocab is None:
            return []
        from models.policy.prompt import words

        skip = {w for text in ignore for w in words(str(text))}
        return [w for w in vocab.unknown_words(instructions) if w not in skip]

    def demo_info(self, demo_id: str) -> dict:
        """{episode_id, task, subtask_index, subtask_instruction} of a reference (empty values when unknown)."""
        if self._demo_info is None:
            p = self.pool
            self._demo_info = {} if p is None else {
                str(d): {"episode_id": str(e), "task": str(t), "subtask_index": int(k), "subtask_instruction": str(s)}
                for d, e, t, k, s in zip(p.demo_id, p.episode_id, p.task, p.subtask_index, p.subtask_instruction)}
        got = self._demo_info.get(demo_id)
        if got is not None:
            return got
        parts = demo_id.rsplit("/", 2)  # MicroDemo ids are f"{episode_id}/{subtask_index}/{start}"
        index = int(parts[1]) if len(parts) == 3 and parts[1].isdigit() else -1
        return {"episode_id": parts[0], "task": "", "subtask_index": index, "subtask_instruction": ""}


def nn_replay_choice(data_dir: str | Path) -> PolicyChoice:
    """Nearest-neighbour replay over the library partition's micro-demos (FileNotFoundError: no library)."""
    from backend.library import NORM_STATS_FILE, library_root
    from backend.runtime.rollout.pool import library_pool
    from models.normalization import NormStats
    from models.policy.nn_replay import NNReplayConfig, NNReplayPolicy

    cfg = NNReplayConfig()
    stats_file = library_root(data_dir) / NORM_STATS_FILE
    if not stats_file.is_file():
        raise FileNotFoundError(f"no library statistics at {stats_file}: run `icivla library build` first")
    pool = library_pool(data_dir, cfg.window_config())
    policy = NNReplayPolicy(pool, NormStats.load(stats_file), cfg)
    return PolicyChoice(NN_REPLAY, policy, None, f"nearest-neighbour replay of the library's {len(pool)} windows "
                        "(no learning, no retrieved context: it copies the nearest window's chunk)", False, pool)


def learned_choice(data_dir: str | Path, policy_dir: str | Path, retriever_dir: str | Path | None = None,
                   fallback_retriever: str | Path | None = None) -> PolicyChoice:
    """The text-action policy at ``policy_dir`` with RD-Encoder contexts from ``retriever_dir`` (None: the retriever
    it was trained with, if still on disk, else ``fallback_retriever`` — e.g. the one the workbench serves, a copy
    shipped beside the policy — else the phase-nn stand-in). A policy trained as ``no-context`` gets no context
    unless ``retriever_dir`` asks for one: a retriever that is merely there (``fallback_retriever``) does not."""
    from backend.runtime.rollout.context import PhaseNNContext
    from backend.runtime.rollout.evaluate import trained_rerank, trained_retriever, trained_variant
    from backend.runtime.rollout.pool import library_pool
    from backend.runtime.rollout.retriever_context import RetrieverContext
    from models.policy.policy import TextActionPolicy

    policy = TextActionPolicy.from_checkpoint(policy_dir)
    pool = library_pool(data_dir, policy.cfg)
    retriever = retriever_dir or trained_retriever(policy_dir) or fallback_retriever
    audit = None
    if trained_variant(policy_dir) == "no-context" and retriever_dir is None:
        ctx, how = None, "none (trained without context, VLA-0 style)"  # demos in its prompt would be out of its data
        if fallback_retriever:  # the served retriever's picks, for the operator's eyes only
            audit = RetrieverContext.from_checkpoint(pool, fallback_retriever,
                                                     cache_dir=Path(data_dir) / "cache" / "policy")
            how += f"; references shown for audit from the RD-Encoder ({fallback_retriever}), not in its prompt"
    elif retriever:
        k = trained_rerank(policy_dir)
        ctx = RetrieverContext.from_checkpoint(pool, retriever, cache_dir=Path(data_dir) / "cache" / "policy",
                                               rerank_top_k=k)
        how = f"RD-Encoder ({retriever})" + (f", its best {k} re-ranked by observation distance" if k else "")
    else:
        ctx, how = PhaseNNContext(pool), "phase-nn stand-in (no retriever given)"
    return PolicyChoice(LEARNED, policy, ctx, f"learned text-action policy ({policy_dir}) · contexts: {how}", True,
                        pool, audit=audit)


def load_policies(data_dir: str | Path, policy_dir: str | Path | None = None,
                  retriever_dir: str | Path | None = None,
                  fallback_retriever: str | Path | None = None) -> list[PolicyChoice]:
    """The learned policy first when ``policy_dir`` is given (a load failure raises: the operator asked for it;
    ``retriever_dir`` / ``fallback_retriever`` as in ``learned_choice``), then nearest-neighbour replay when the
    library holds demos. FileNotFoundError when there is nothing to serve."""
    choices = []
    if policy_dir is not None:
        choices.append(learned_choice(data_dir, policy_dir, retriever_dir, fallback_retriever))
    try:
        choices.append(nn_replay_choice(data_dir))
    except FileNotFoundError as e:
        if not choices:
            raise
        log.warning("nn-replay not available: %s", e)
    return choices


__all__ = ["LEARNED", "NN_REPLAY", "PolicyChoice", "learned_choice", "load_policies", "nn_replay_choice"]
