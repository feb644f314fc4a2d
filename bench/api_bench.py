"""API latency floor: p50/p99 of health, listing, stats and image requests with 8 keep-alive clients.

    python bench/api_bench.py [--requests 100] [--clients 8] [--json] [--out results/api_bench.json]

One run builds a tiny library (one real scripted-expert episode of SingleArmGrasp, copied under 8 ids) and serves
the same API twice, in a child process (so the clients' threads do not share its interpreter):
  (a) ``app.api_server.ApiServer`` as the workbench runs it: a listening socket made with ``IPPROTO_TCP`` and
      ``TCP_NODELAY``, so asyncio sets ``TCP_NODELAY`` on every accepted connection;
  (b) the same-run peer: a socket made as ``socket(AF_INET, SOCK_STREAM)`` (protocol 0, what ``app/serve.py`` had),
      whose connections keep Nagle's algorithm on;
  (c) a second peer: (a) with uvicorn's pure-Python h11 parser instead of httptools (what ran before httptools was
      a dependency).
Each endpoint is hit by ``--clients`` threads, each on one keep-alive ``http.client`` connection, ``--requests``
times after 5 warm-up requests, in ``--rounds`` interleaved rounds (load from other processes falls on every
server alike). Targets: p50 ≤ 5 ms for /healthz and the episode listing, p99 ≤ 50 ms. Results go to
``results/api_bench.json`` with provenance (``app.commands.provenance.write_result``).
"""

from __future__ import annotations

import argparse
import http.client
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
os.environ.setdefault("MUJOCO_GL", "egl")  # before mujoco is imported

import numpy as np  # noqa: E402

TARGET_P50_MS, TARGET_P99_MS = 5.0, 50.0
N_EPISODES = 8


def build_library(data_dir: Path) -> str:
    """A tiny library: one real expert episode under ``N_EPISODES`` ids; returns one micro-demo id."""
    import copy

    from backend.library import Library, LibraryConfig
    from backend.library.build import ensure_stats
    from backend.library.schema import EpisodeData
    from sim import EnvConfig, make_env
    from sim.experts.runner import run_expert

    rec = run_expert(make_env("SingleArmGrasp", EnvConfig()), 0, record_images=True)
    ep = EpisodeData.from_record(rec, "bench-0", "library")
    ensure_stats(data_dir)  # the shipped statistics cut the micro-demos
    lib = Library(LibraryConfig(data_dir=data_dir))
    for i in range(N_EPISODES):
        e = copy.deepcopy(ep)
        e.episode_id = f"bench-{i}"
        lib.add_episode(e)
    rows, _ = lib.list_demos(limit=1)
    return rows[0]["demo_id"]


def serve(data_dir: Path) -> None:
    """Child process: both servers on one library; print their ports, serve until stdin closes."""
    from app.api_server import ApiServer
    from backend.api import create_app
    from backend.api.trust import TrustPolicy
    from backend.library import Library, LibraryConfig

    lib = Library(LibraryConfig(data_dir=data_dir))
    def make_app(port: int):
        return create_app(library=lib, recordings_dir=data_dir / "recordings", trust=TrustPolicy(port=port))

    servers = {name: ApiServer(make_app, nodelay=nodelay, http=http).start()
               for name, nodelay, http in (("nodelay", True, "auto"), ("protocol0", False, "auto"),
                                           ("nodelay_h11", True, "h11"))}
    http_impl = {name: s.http_implementation for name, s in servers.items()}
    print(json.dumps({"ports": {name: s.port for name, s in servers.items()}, "http": http_impl}), flush=True)
    sys.stdin.read()
    for s in servers.values():
        s.stop()


def hammer(port: int, path: str, clients: int, n: int) -> dict:
    """``clients`` threads, one keep-alive connection each, ``n`` timed GETs of ``path`` each."""
    times: list[list[float]] = [[] for _ in range(clients)]
    errors: list[str] = []
    start = threading.Barrier(clients)

    def client(i: int) -> None:
        conn = http.client.HTTPConnection("127.0.0.1", port, timeout=30)
        try:
            for k in range(5 + n):
                if k == 5:
                    start.wait()
                t0 = time.perf_counter()
                conn.request("GET", path)
                r = conn.getresponse()
                r.read()
                dt = time.perf_counter() - t0
                if r.status != 200:
                    errors.append(f"{path}: {r.status}")
                if k >= 5:
                    times[i].append(dt)
        finally:
            conn.close()

    threads = [threading.Thread(target=client, args=(i,)) for i in range(clients)]
    t0 = time.perf_counter()
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    return {"ms": np.concatenate([np.asarray(t) for t in times]) * 1e3, "wall_s": time.perf_counter() - t0,
            "errors": len(errors)}


def merge(rounds: list[dict]) -> dict:
    a = np.concatenate([r["ms"] for r in rounds])
    return {"n": int(a.size), "p50_ms": float(np.percentile(a, 50)), "p99_ms": float(np.percentile(a, 99)),
            "mean_ms": float(a.mean()), "max_ms": float(a.max()),
            "requests_per_s": float(a.size / sum(r["wall_s"] for r in rounds)),
            "errors": int(sum(r["errors"] for r in rounds))}


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--requests", type=int, default=100, help="timed requests per client and endpoint")
    ap.add_argument("--clients", type=int, default=8, help="keep-alive client connections (threads)")
    ap.add_argument("--rounds", type=int, default=4, help="interleaved rounds the requests are split into")
    ap.add_argument("--json", action="store_true", help="print the result as one JSON object last")
    ap.add_argument("--out", default=str(ROOT / "results" / "api_bench.json"))
    ap.add_argument("--serve", help=argparse.SUPPRESS)  # internal: the child process serving DATA_DIR
    args = ap.parse_args(argv)
    if args.serve:
        return serve(Path(args.serve))

    load_before = os.getloadavg()
    with tempfile.TemporaryDirectory(prefix="icivla-api-bench-") as tmp:
        data = Path(tmp)
        demo_id = build_library(data)
        child = subprocess.Popen([sys.executable, __file__, "--serve", str(data)], stdin=subprocess.PIPE,
                                 stdout=subprocess.PIPE, text=True, cwd=ROOT,
                                 env={**os.environ, "PYTHONPATH": str(ROOT)})
        try:
            hello = json.loads(child.stdout.readline())
            ports = hello["ports"]
            endpoints = {"healthz": "/healthz", "episodes": "/api/library/episodes?limit=50",
                         "stats": "/api/library/stats",
                         "image": f"/api/library/items/{demo_id}/images/overhead"}
            # Interleaved rounds (every server on every endpoint, then again) so load from other processes on a
            # shared machine falls on all of them alike.
            samples = {server: {name: [] for name in endpoints} for server in ports}
            per_round = max(1, args.requests // args.rounds)
            for _ in range(args.rounds):
                for name, path in endpoints.items():
                    for server, port in ports.items():
                        samples[server][name].append(hammer(port, path, args.clients, per_round))
            runs = {server: {name: merge(rs) for name, rs in by_ep.items()} for server, by_ep in samples.items()}
        finally:
            child.stdin.close()
            child.wait(30)

    ours, peer, h11 = runs["nodelay"], runs["protocol0"], runs["nodelay_h11"]
    result = {
        "clients": args.clients, "requests_per_client": args.requests, "rounds": args.rounds, "endpoints": endpoints,
        "targets": {"p50_ms": TARGET_P50_MS, "p99_ms": TARGET_P99_MS, "p50_applies_to": ["healthz", "episodes"]},
        "http_implementation": hello["http"],
        "nodelay": ours, "protocol0_peer": peer, "h11_peer": h11,
        "p50_ratio_peer_over_ours": {k: peer[k]["p50_ms"] / ours[k]["p50_ms"] for k in ours},
        "p50_ratio_h11_over_ours": {k: h11[k]["p50_ms"] / ours[k]["p50_ms"] for k in ours},
        "meets_targets": all(ours[k]["p50_ms"] <= TARGET_P50_MS for k in ("healthz", "episodes"))
        and all(v["p99_ms"] <= TARGET_P99_MS for v in ours.values()),
        "loadavg_before": list(load_before), "loadavg_after": list(os.getloadavg()),
    }
    from app.commands.provenance import write_result

    write_result(args.out, result)
    for k in ours:
        print(f"{k:9s} TCP_NODELAY p50 {ours[k]['p50_ms']:6.2f} ms  p99 {ours[k]['p99_ms']:6.2f} ms | protocol-0 peer "
              f"p50 {peer[k]['p50_ms']:6.2f} ms  p99 {peer[k]['p99_ms']:6.2f} ms | "
              f"×{result['p50_ratio_peer_over_ours'][k]:.1f} | h11 p50 {h11[k]['p50_ms']:6.2f} ms "
              f"p99 {h11[k]['p99_ms']:6.2f} ms")
    print(f"targets (p50 ≤ {TARGET_P50_MS:g} ms healthz/episodes, p99 ≤ {TARGET_P99_MS:g} ms): "
          f"{'met' if result['meets_targets'] else 'NOT met'} → {args.out}")
    if args.json:
        print(json.dumps(result, default=float))
    return result


if __name__ == "__main__":
    main()
