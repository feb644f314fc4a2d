"""Why the retriever's ladder does not rise: simple rankers and the mining targets on the data of a trained run.

    PYTHONPATH=. nice -n 15 python3 bench/retriever_diagnosis.py [--data-dir /work/data-retriever] \
        [--episodes DIR] [--run-dir DIR] [--out results/retriever_diagnosis.json]

Figures (validation queries against the library, relevance as ``icivla retriever eval``: the DTW-best library item of
the query's subtask from its recorded future): Recall@1 of a standardised-proprio L2 nearest neighbour (whole library,
and within the query's subtask), of the nearest phase within the subtask; how close the runner-up's DTW is to the
relevant item's; and on retriever_train, the share of anchors whose mined positive (``positives_<m>.npy`` of the run)
is the DTW-best item of its whole subtask (what evaluation calls relevant), per cycle.
"""

import argparse
import os
import sys

os.environ.setdefault("OMP_NUM_THREADS", "1")
sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import numpy as np

from app.commands.provenance import write_result
from backend.library import Library, LibraryConfig
from models.retriever.data import DemoSet, partition_demos
from models.retriever.dtw import dtw_pairs
from models.retriever.evaluate import relevance
from models.retriever.mining import dtw_argmin, dtw_argmin_same_task

ap = argparse.ArgumentParser()
ap.add_argument("--data-dir", default="/work/data-retriever")
ap.add_argument("--episodes", help="default: <data dir>/episodes/retriever")
ap.add_argument("--run-dir", help="default: <data dir>/retriever/full")
ap.add_argument("--out", default="results/retriever_diagnosis.json")
args = ap.parse_args()
D = args.data_dir
E = args.episodes or D + "/episodes/retriever"
RUN = args.run_dir or D + "/retriever/full"
lib = Library(LibraryConfig(data_dir=D))
qd = partition_demos(E, "validation", D); ld = lib.demos()
Q, L = DemoSet.pair(qd, ld)
rel, cost = relevance(Q, L)
ok = rel >= 0
def rec1(rank):  # rank: (Q,) top-1 index
    return float(np.mean(rank[ok] == rel[ok]) * 100)
def pro(ds): return np.stack([d.proprio for d in ds.demos]).astype(np.float64)
qp, lp = pro(Q), pro(L)
sc = qp.std(0) + 1e-6
# proprio-only L2 NN, whole library / same subtask (oracle label)
d = (((qp[:, None] - lp[None]) / sc) ** 2).sum(-1)
out = {"queries": int(ok.sum())}
out["proprio_nn_R@1"] = rec1(np.argmin(d, 1))
d2 = np.where(Q.subtask[:, None] == L.subtask[None], d, np.inf)
out["proprio_nn_same_subtask_R@1"] = rec1(np.argmin(d2, 1))
# phase-only within subtask (how much is just "where in the subtask")
dp = np.where(Q.subtask[:, None] == L.subtask[None], np.abs(Q.phase[:, None] - L.phase[None]), np.inf)
out["phase_nn_same_subtask_R@1"] = rec1(np.argmin(dp, 1))
# how separable: cost of the relevant item vs the runner-up (near-ties make R@1 a coin toss)
gaps = []
for s in np.unique(Q.subtask):
    qi = np.nonzero((Q.subtask == s) & ok)[0]; li = np.nonzero(L.subtask == s)[0]
    if len(li) < 2 or not len(qi): continue
    c = dtw_pairs(Q.waypoints, L.waypoints, np.repeat(qi, len(li)), np.tile(li, len(qi))).reshape(len(qi), len(li))
    c.sort(1); gaps += list((c[:, 1] - c[:, 0]) / np.maximum(c[:, 0], 1e-9))
gaps = np.array(gaps)
out["relevant_vs_runner_up_rel_gap_median"] = float(np.median(gaps))
out["share_runner_up_within_10pct"] = float(np.mean(gaps < 0.10) * 100)
# training side: mined positives (full run) vs the eval-style target on the train set
T = DemoSet(partition_demos(E, "retriever_train", D))
best_all, _ = dtw_argmin_same_task(T)   # whole same-task pool (what no_semantic mines)
# eval-style: same subtask pool
sub_best = np.full(len(T), -1)
for s in np.unique(T.subtask):
    m = np.nonzero(T.subtask == s)[0]
    cand = np.broadcast_to(m, (len(m), len(m))).copy(); cand[T.episode[m][:, None] == T.episode[cand]] = -1
    sub_best[m], _ = dtw_argmin(T, cand, m)
for c in range(100):
    if not os.path.isfile(f"{RUN}/positives_{c}.npy"):
        break
    p = np.load(f"{RUN}/positives_{c}.npy")
    out[f"train_positives_{c}_equal_subtask_dtw_best_%"] = float(np.mean(p == sub_best) * 100)
out["train_same_task_best_equal_subtask_best_%"] = float(np.mean(best_all == sub_best) * 100)
write_result(args.out, out)
print(out)
