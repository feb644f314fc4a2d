"""InfoNCE on a hand-made batch against its value computed by hand; masks; the ε stop rule of mining."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from models.retriever.configuration_retriever import MiningConfig
from models.retriever.losses import info_nce
from models.retriever.mining import fraction_changed, should_stop


def test_info_nce_hand_computed():
    # anchor 0 = e1: positive at 60° (cos 0.5), negatives e1 (cos 1) and -e1 (cos -1)
    # anchor 1 = e2: positive e2 (cos 1), negatives at cos 0 and 0
    a = torch.tensor([[1.0, 0.0], [0.0, 1.0]])
    p = torch.tensor([[0.5, math.sqrt(3) / 2], [0.0, 1.0]])
    n = torch.tensor([[[1.0, 0.0], [-1.0, 0.0]], [[1.0, 0.0], [-1.0, 0.0]]])
    tau = 0.07
    l0 = -math.log(math.exp(0.5 / tau) / (math.exp(0.5 / tau) + math.exp(1 / tau) + math.exp(-1 / tau)))
    l1 = -math.log(math.exp(1 / tau) / (math.exp(1 / tau) + 2 * math.exp(0.0)))
    # by hand: l0 = log(1 + e^{(1-0.5)/0.07} + e^{(-1-0.5)/0.07}) = 7.14365, l1 = log(1 + 2 e^{-1/0.07}) ≈ 1.25e-6
    assert abs(l0 - 7.143647) < 1e-5
    got = info_nce(a, p, n, tau=tau)
    assert abs(float(got) - (l0 + l1) / 2) < 1e-5


def test_info_nce_masks_and_in_batch():
    a = torch.tensor([[1.0, 0.0], [0.0, 1.0]])
    p = torch.tensor([[1.0, 0.0], [0.0, 1.0]])
    n = torch.tensor([[[0.0, 1.0]], [[1.0, 0.0]]])
    tau = 0.5
    # masking every negative leaves only the positive: loss 0
    assert float(info_nce(a, p, n, tau, negatives_mask=torch.zeros(2, 1, dtype=torch.bool))) == pytest.approx(0.0)
    # in-batch: anchor 0 also sees positive 1 (cos 0), anchor 1 sees positive 0 (cos 0)
    extra_mask = torch.tensor([[False, True], [True, False]])
    got = info_nce(a, p, n, tau, extra=p, extra_mask=extra_mask)
    want = -math.log(math.exp(2) / (math.exp(2) + 2 * math.exp(0)))
    assert float(got) == pytest.approx(want, abs=1e-6)
    with pytest.raises(ValueError):
        info_nce(a, p, n[:, :, :1], tau)


def test_epsilon_stop_rule():
    cfg = MiningConfig(epsilon=0.05, max_cycles=5)
    prev = np.arange(100)
    cur = prev.copy()
    cur[:4] += 1  # 4 % of the positives changed
    assert fraction_changed(prev, cur) == pytest.approx(0.04)
    assert "stable" in should_stop(0.04, 2, cfg)
    cur[:5] = -1  # 5 %: not below epsilon, keep going
    assert should_stop(fraction_changed(prev, cur), 2, cfg) is None
    assert should_stop(None, 0, cfg) is None  # the first mining has nothing to compare with
    assert "max_cycles" in should_stop(0.5, 5, cfg)
    with pytest.raises(ValueError):
        MiningConfig(no_dtw=True, no_semantic_filter=True)
