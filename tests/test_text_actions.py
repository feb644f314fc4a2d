"""Text actions: config validation, statistics JSON, round-trip error on real expert episodes bounded by half a bin,
tolerant decoding (short, long, partial, out of range, unparsable), token budget and vocabulary."""

from __future__ import annotations

import numpy as np
import pytest

from models.normalization import NormStats
from models.text_actions import ActionVocab, TextActionCodec, TextActionConfig, TextActionDecodeError
from sim import EnvConfig, make_env
from sim.constants import GRIPPER_DIMS
from sim.experts.runner import NoiseConfig, run_expert


@pytest.fixture(scope="module")
def episodes():
    env = make_env("SingleArmGrasp", EnvConfig(render=False))
    recs = [run_expert(env, s, NoiseConfig(joint_std=n)) for s, n in [(0, 0.0), (1, 0.0), (2, 0.02), (3, 0.0)]]
    env.close()
    assert all(r.success for r in recs)
    return recs


@pytest.fixture(scope="module")
def codec(episodes):
    train = episodes[:3]
    stats = NormStats.fit([r.actions for r in train], [r.proprio for r in train], meta={"episodes": 3})
    return TextActionCodec(TextActionConfig(), stats)


def test_config_rejects_bad_values():
    for kw, msg in [({"bins": 1}, "bins"), ({"chunk_len": 0}, "chunk_len"), ({"chunk_rate": 0}, "chunk_rate")]:
        with pytest.raises(ValueError, match=msg):
            TextActionConfig(**kw)
    c = TextActionConfig()
    assert c.numbers_per_chunk == 112 and 0.5 <= c.span_s <= 1.0


def test_stats_json_round_trip(codec, tmp_path):
    path = tmp_path / "stats.json"
    codec.stats.save(path)
    back = NormStats.load(path)
    np.testing.assert_array_equal(back.action.low, codec.stats.action.low)
    np.testing.assert_array_equal(back.proprio.high, codec.stats.proprio.high)
    assert back.meta == {"episodes": 3}
    with pytest.raises(ValueError, match="dims"):
        TextActionCodec(TextActionConfig(dims=7), back)


def test_round_trip_error_is_at_most_half_a_bin(episodes, codec):
    half = codec.bin_width() / 2 + 1e-6
    for rec in episodes[:3]:  # the training episodes: every value is inside the fitted range
        for t in range(len(rec.actions)):
            chunk = codec.chunk(rec.actions, t)
            res = codec.decode_actions(codec.encode_actions(chunk))
            assert res.exact
            assert np.all(np.abs(res.actions - chunk) <= half)
        p = rec.proprio[40]
        back = codec.decode_proprio(codec.encode_proprio(p))
        assert back.ok and np.all(np.abs(back.actions[0] - p) <= codec.bin_width("proprio") / 2 + 1e-6)
    # Joints in rad: a ~2 rad range over 255 steps; gripper in opening units.
    joints = [i for i in range(14) if i not in GRIPPER_DIMS]
    assert np.max(half[joints]) < 0.01 and np.max(half[list(GRIPPER_DIMS)]) <= 1 / 255


def test_held_out_values_outside_the_range_are_clipped_not_wrapped(episodes, codec):
    rec = episodes[3]
    chunk = codec.chunk(rec.actions, 50) + 10.0  # far above every training maximum
    levels = np.array(codec.encode_actions(chunk).split(), int)
    assert levels.min() == levels.max() == codec.config.bins - 1


def test_chunk_samples_every_rth_step_and_pads_past_the_end(episodes, codec):
    a = episodes[0].actions
    c = codec.config
    np.testing.assert_array_equal(codec.chunk(a, 10), a[10 : 10 + c.chunk_rate * c.chunk_len : c.chunk_rate])
    tail = codec.chunk(a, len(a) - 3)
    np.testing.assert_array_equal(tail[1:], np.repeat(a[-1:], c.chunk_len - 1, axis=0))
    with pytest.raises(IndexError):
        codec.chunk(a, len(a))


def test_tolerant_decoding(episodes, codec):
    chunk = codec.chunk(episodes[0].actions, 60)
    words = codec.encode_actions(chunk).split()
    k, d = codec.config.chunk_len, codec.config.dims
    exact = codec.decode_actions(" ".join(words)).actions

    short = codec.decode_actions(" ".join(words[: 3 * d]))  # 3 of k steps
    assert short.ok and short.padded_steps == k - 3 and short.actions.shape == (k, d)
    np.testing.assert_array_equal(short.actions[:3], exact[:3])
    np.testing.assert_array_equal(short.actions[3:], np.repeat(exact[2:3], k - 3, axis=0))

    partial = codec.decode_actions(" ".join(words[: 3 * d + 5]))  # an incomplete 4th step is dropped, not guessed
    assert partial.ok and partial.dropped_numbers == 5 and partial.padded_steps == k - 3

    long = codec.decode_actions(" ".join(words + words[:20]))
    assert long.ok and long.dropped_numbers == 20 and not long.exact
    np.testing.assert_array_equal(long.actions, exact)

    wild = list(words)
    wild[0], wild[1] = "-7", str(codec.config.bins + 40)
    clipped = codec.decode_actions("\n".join(wild))  # any whitespace separates
    assert clipped.ok and clipped.clipped == 2
    assert clipped.actions[0, 0] == codec.from_bins(0)[0] and clipped.actions[0, 1] == codec.from_bins(
        np.full(d, codec.config.bins - 1))[1]

    for bad, why in [("", "need at least"), ("1 2 3", "need at least"), (" ".join(words[:20]) + " 3.5", "'3.5'"),
                     ("up up down", "'up'"), (None, "expected str")]:
        res = codec.decode_actions(bad)
        assert not res.ok and res.actions is None and why in res.error
    with pytest.raises(TextActionDecodeError, match="not an integer"):
        codec.decode_actions_or_raise("12 x 4")


def test_token_budget_and_vocabulary(episodes, codec):
    text = codec.encode_actions(codec.chunk(episodes[0].actions, 0))
    assert len(text.split()) == 112 and len(text) <= 112 * 4
    vocab = ActionVocab(codec.config, extra=("reach",))
    ids = vocab.encode(text)
    assert len(ids) == 112 and vocab.unk_id not in ids
    assert vocab.decode([vocab.bos_id, *ids, vocab.eos_id]) == text
    assert vocab.ids["0"] == vocab.number_offset and len(vocab) == 5 + 256 + 1
    assert vocab.encode("12 zz") == [vocab.number_offset + 12, vocab.unk_id]
    with pytest.raises(ValueError, match="repeat"):
        ActionVocab(codec.config, extra=("7",))


def test_tokenizers_export_matches_when_installed(codec):
    pytest.importorskip("tokenizers")
    vocab = ActionVocab(codec.config)
    tok = vocab.to_tokenizers()
    assert tok.encode("3 200 17").ids == vocab.encode("3 200 17")
