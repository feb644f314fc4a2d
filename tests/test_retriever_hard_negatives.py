"""Hard negatives (``MiningConfig.hard_negatives``): the semantic top-k items of the anchor's subtask whose DTW is at
least ratio × the positive's, in cosine order, then the phase-misaligned sample; the paper's recipe is unchanged."""

import numpy as np
import pytest

from models.retriever.configuration_retriever import MiningConfig
from models.retriever.data import DemoSet
from models.retriever.mining import hard_negatives, merge_negatives, mine
from retriever_fixtures import toy_demos


class Labels:
    subtask = np.array([0, 0, 0, 0, 1, 0])


def test_hard_negatives_on_a_hand_made_row():
    cand = np.array([[4, 1, 2, 3, 5, -1]])  # cosine order; 4 is another subtask
    costs = np.array([[9.0, 1.0, 2.5, 1.5, 3.0, np.inf]])
    got = hard_negatives(Labels, cand, costs, positive=np.array([1]), cost=np.array([1.0]), n_neg=3, ratio=2.0)
    assert got.tolist() == [[2, 5, -1]]  # 1 is the positive, 3 too close in DTW (1.5 < 2 × 1.0), 4 other subtask
    assert merge_negatives(got, np.array([[5, 7, 8]])).tolist() == [[2, 5, 7]]  # no repeats, fill in order


def test_mining_with_hard_negatives_keeps_positives_and_fills_slots():
    ds = DemoSet(toy_demos(range(8), "retriever_train"))
    emb = np.random.default_rng(0).normal(size=(len(ds), 16)).astype(np.float32)
    emb /= np.linalg.norm(emb, axis=1, keepdims=True)
    base = mine(emb, ds, MiningConfig(top_k=16, n_negatives=5), np.random.default_rng(1))
    hard = mine(emb, ds, MiningConfig(top_k=16, n_negatives=5, hard_negatives=True), np.random.default_rng(1))
    np.testing.assert_array_equal(base.positive, hard.positive)
    assert hard.info["hard_negatives_per_anchor"] > 0
    assert ((hard.negatives >= 0).sum(1) >= (base.negatives >= 0).sum(1)).all()
    for i in range(len(ds)):
        n = hard.negatives[i][hard.negatives[i] >= 0]
        assert len(set(n)) == len(n) and hard.positive[i] not in n
        assert (ds.subtask[n] == ds.subtask[i]).all() and (ds.episode[n] != ds.episode[i]).all()


def test_config_keeps_old_runs_resumable_and_rejects_bad_combos():
    assert "hard_negatives" not in MiningConfig().to_dict()  # written as before the option existed
    assert MiningConfig(hard_negatives=True).variant == "hard_negatives"
    with pytest.raises(ValueError, match="hard_negatives needs"):
        MiningConfig(hard_negatives=True, no_dtw=True)
    with pytest.raises(ValueError, match="hard_cost_ratio"):
        MiningConfig(hard_cost_ratio=1.0)
