"""The exact partitioned index: every search equals a brute-force scan, through batch builds, row-by-row inserts,
cell splits and deletes, with and without filters, on clustered and on structureless vectors."""

import numpy as np
import pytest

from backend.library.vector_index import VectorIndex, VectorIndexConfig

D = 32


def clustered(rng, n, centres=20, noise=0.3, unit=True):
    c = rng.standard_normal((centres, D))
    c /= np.linalg.norm(c, axis=1, keepdims=True)
    lab = rng.integers(0, centres, n)
    v = c[lab] + noise * rng.standard_normal((n, D)) / np.sqrt(D)
    if unit:
        v /= np.linalg.norm(v, axis=1, keepdims=True)
    else:
        v *= rng.uniform(0.5, 2.0, (n, 1))
    return v.astype(np.float32), lab


def brute(v, alive, q, k, mask):
    d = ((v - q) ** 2).sum(1)
    idx = np.nonzero(alive & mask)[0]
    top = idx[np.argsort(d[idx], kind="stable")[:k]]
    return d[top]


def labels(lab, i):
    return (f"t{lab % 3}", f"s{lab % 2}"), f"e{i // 10}", ("library" if i % 4 else "validation"), "expert"


def fill(index, v, lab, rows):
    meta = [labels(lab[i], i) for i in rows]
    index.add(v[rows], [m[0] for m in meta], [m[1] for m in meta], [m[2] for m in meta], [m[3] for m in meta],
              [int(i) for i in rows])


def check(index, v, lab, alive, rng, queries=40):
    meta = [labels(lab[i], i) for i in range(len(v))]
    for _ in range(queries):
        i = int(rng.integers(len(v)))
        q = (v[i] + 0.1 * rng.standard_normal(D)).astype(np.float32)
        for k, filt in ((3, {}), (5, {"task": meta[i][0][0], "subtask": meta[i][0][1]}),
                        (3, {"task": meta[i][0][0], "partition": "library", "exclude_episode": meta[i][1]})):
            mask = np.array([(filt.get("task") in (None, m[0][0])) and (filt.get("subtask") in (None, m[0][1]))
                             and (filt.get("partition") in (None, m[2])) and m[1] != filt.get("exclude_episode")
                             for m in meta])
            got = index.search(q, k, **filt)
            want = brute(v, alive, q, k, mask)
            assert len(got) == len(want)
            np.testing.assert_allclose([d for _, d in got], want, rtol=1e-4, atol=1e-4)
            for r, d in got:  # each returned row is alive, matches the filters and has the distance reported
                assert alive[r] and mask[r]
                assert abs(((v[r] - q) ** 2).sum() - d) < 1e-3


@pytest.mark.parametrize("unit", [True, False])
def test_batch_build_equals_brute_force(unit):
    rng = np.random.default_rng(0)
    v, lab = clustered(rng, 3000, unit=unit)
    index = VectorIndex(D, VectorIndexConfig(cell_size=32, max_cell=128))
    fill(index, v, lab, np.arange(len(v)))
    assert len(index.cells) > 40  # it did cluster
    check(index, v, lab, np.ones(len(v), bool), rng)
    index.search(v[0], 3)
    assert index.last_cells_read < len(index.cells) / 4  # clustered data: the bound pruned most cells


def test_inserts_splits_and_deletes_stay_exact():
    rng = np.random.default_rng(1)
    v, lab = clustered(rng, 2400)
    index = VectorIndex(D, VectorIndexConfig(cell_size=16, max_cell=64, min_batch_cluster=64))
    alive = np.zeros(len(v), bool)
    fill(index, v, lab, np.arange(600))  # a batch build...
    alive[:600] = True
    cells = len(index.cells)
    for s in range(600, 2400, 10):  # ...then one episode (10 rows) at a time, as the library adds them
        fill(index, v, lab, np.arange(s, s + 10))
        alive[s:s + 10] = True
    assert len(index.cells) > cells  # inserts split grown cells
    check(index, v, lab, alive, rng)
    for e in rng.choice(240, 80, replace=False):
        assert index.remove_episode(f"e{e}") == 10
        alive[e * 10:(e + 1) * 10] = False
    assert index.remove_episode("e-unknown") == 0 and len(index) == alive.sum()
    check(index, v, lab, alive, rng)
    gone = int(np.nonzero(~alive)[0][0])
    assert gone not in [r for r, _ in index.search(v[gone], 5)]


def test_structureless_vectors_are_still_exact():
    rng = np.random.default_rng(2)
    v = rng.standard_normal((1500, D)).astype(np.float32)
    lab = rng.integers(0, 6, len(v))
    index = VectorIndex(D, VectorIndexConfig(cell_size=32, max_cell=128))
    fill(index, v, lab, np.arange(len(v)))
    alive = np.ones(len(v), bool)
    check(index, v, lab, alive, rng, queries=15)
    index.search(v[0], 3)
    assert index.last_cells_read == -1  # the bounds could not prune: it fell back to one full product
    for e in range(0, 150, 3):
        index.remove_episode(f"e{e}")
        alive[e * 10:(e + 1) * 10] = False
    check(index, v, lab, alive, rng, queries=15)


def test_bad_input_is_refused_and_loses_nothing():
    rng = np.random.default_rng(3)
    v, lab = clustered(rng, 50)
    index = VectorIndex(D)
    fill(index, v, lab, np.arange(50))
    with pytest.raises(ValueError, match="shape"):
        index.add(np.zeros((2, D + 1)), [("a", "b")] * 2, ["e"] * 2, ["p"] * 2, ["s"] * 2, [0, 1])
    with pytest.raises(ValueError, match="non-finite"):
        index.add(np.full((1, D), np.nan), [("a", "b")], ["e"], ["p"], ["s"], [0])
    with pytest.raises(ValueError, match="same length"):
        index.add(np.zeros((2, D)), [("a", "b")], ["e"] * 2, ["p"] * 2, ["s"] * 2, [0, 1])
    with pytest.raises(ValueError, match="query"):
        index.search(np.zeros(D + 1), 3)
    with pytest.raises(ValueError, match="k must"):
        index.search(v[0], 0)
    with pytest.raises(ValueError, match="cell_size"):
        VectorIndexConfig(cell_size=64, max_cell=100)
    assert len(index) == 50 and index.search(v[0], 1)[0][0] == 0
    assert index.search(v[0], 3, task="no such task") == []
    assert index.search(v[0], 3, partition="no such partition") == []
