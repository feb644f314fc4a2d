"""Wilson score intervals against reference values (statsmodels' proportion_confint(method="wilson"), worked by
hand from its formula)."""

import pytest

from backend.runtime.rollout.wilson import wilson_interval


@pytest.mark.parametrize("k, n, lo, hi", [
    (8, 10, 0.4902, 0.9433),
    (0, 10, 0.0, 0.2775),
    (10, 10, 0.7225, 1.0),
    (45, 50, 0.7864, 0.9565),
    (1, 20, 0.0089, 0.2361),
])
def test_wilson_matches_reference_values(k, n, lo, hi):
    got = wilson_interval(k, n)
    assert got == pytest.approx((lo, hi), abs=5e-5)
    assert 0.0 <= got[0] <= k / n <= got[1] <= 1.0


def test_wider_at_higher_confidence_and_narrower_with_more_trials():
    lo90, hi90 = wilson_interval(8, 10, 0.90)
    lo95, hi95 = wilson_interval(8, 10)
    assert lo95 < lo90 and hi90 < hi95
    assert wilson_interval(80, 100)[1] - wilson_interval(80, 100)[0] < hi95 - lo95


@pytest.mark.parametrize("k, n, conf, msg", [(1, 0, 0.95, "n must be"), (11, 10, 0.95, "successes"),
                                             (-1, 10, 0.95, "successes"), (1, 10, 1.0, "confidence")])
def test_bad_input_is_rejected(k, n, conf, msg):
    with pytest.raises(ValueError, match=msg):
        wilson_interval(k, n, conf)
