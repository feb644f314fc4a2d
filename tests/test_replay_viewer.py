"""The rerun web viewer for a recording: serves on 127.0.0.1 only, answers HTTP 200, one at a time, stops by pid."""

from __future__ import annotations

import os
import time
import urllib.request
from urllib.parse import parse_qs, urlparse

import numpy as np
import pytest
from fastapi.testclient import TestClient

from backend.api import create_app
from backend.runtime.recording import ReplayViewer, RunRecorder, viewer_url
from backend.runtime.recording.replay_viewer import rerun_binary

pytestmark = pytest.mark.skipif(not rerun_binary().is_file(), reason="the rerun-sdk wheel has no viewer binary")

NO_PROXY = urllib.request.build_opener(urllib.request.ProxyHandler({}))


@pytest.fixture(scope="module")
def rrd(tmp_path_factory):
    rec = RunRecorder.create(tmp_path_factory.mktemp("recordings"), "test", "Replay", 0)
    for t in range(5):
        rec.log_step(t, images={"overhead": np.full((24, 32, 3), 10 * t, np.uint8)}, proprio=np.zeros(14),
                     gripper_pos=np.zeros((2, 3)), subtask_index=0, subtask="wait")
    return rec.close("success")


@pytest.fixture()
def replay():
    r = ReplayViewer()
    yield r
    r.close()


def listening_addresses(pid: int) -> set[tuple[str, int]]:
    """(local address, port) of every TCP socket in LISTEN state that process ``pid`` holds (from /proc)."""
    inodes = set()
    for fd in os.listdir(f"/proc/{pid}/fd"):
        try:
            target = os.readlink(f"/proc/{pid}/fd/{fd}")
        except OSError:
            continue
        if target.startswith("socket:["):
            inodes.add(target[8:-1])
    out = set()
    for table in ("tcp", "tcp6"):
        with open(f"/proc/{pid}/net/{table}") as f:
            next(f)
            for line in f:
                cols = line.split()
                local, state, inode = cols[1], cols[3], cols[9]
                if state == "0A" and inode in inodes:  # 0A: LISTEN
                    addr, port = local.split(":")
                    out.add((_ip(addr), int(port, 16)))
    return out


def _ip(hex_addr: str) -> str:
    if len(hex_addr) == 8:  # IPv4, little-endian
        return ".".join(str(int(hex_addr[i:i + 2], 16)) for i in (6, 4, 2, 0))
    return "ipv6:" + hex_addr


def gone(pid: int, timeout: float = 5.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            with open(f"/proc/{pid}/stat") as f:
                if f.read().split(")")[-1].split()[0] == "Z":  # a zombie has exited
                    return True
        except FileNotFoundError:
            return True
        time.sleep(0.05)
    return False


def test_url_scheme():
    assert viewer_url("127.0.0.1", 9090, 9876) == (
        "http://127.0.0.1:9090/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A9876%2Fproxy"
    )


def test_viewer_serves_on_loopback_only_and_stops(replay, rrd):
    url = replay.start(rrd)
    pid = replay.pid
    u = urlparse(url)
    assert u.hostname == "127.0.0.1" and u.port == replay.web_port
    assert parse_qs(u.query)["url"] == [f"rerun+http://127.0.0.1:{replay.grpc_port}/proxy"]
    with NO_PROXY.open(f"http://127.0.0.1:{replay.web_port}/", timeout=5) as r:
        assert r.status == 200 and b"Rerun" in r.read()
    listening = listening_addresses(pid)
    assert ("127.0.0.1", replay.web_port) in listening and ("127.0.0.1", replay.grpc_port) in listening
    assert {addr for addr, _ in listening} == {"127.0.0.1"}, listening  # nothing on 0.0.0.0 or [::]
    replay.stop()
    assert not replay.running and replay.url is None
    assert gone(pid)


def test_a_new_replay_stops_the_previous_one(replay, rrd):
    replay.start(rrd)
    first = replay.pid
    replay.start(rrd)
    assert replay.running and replay.pid != first
    assert gone(first)


def test_missing_file_is_refused(replay, tmp_path):
    with pytest.raises(FileNotFoundError):
        replay.start(tmp_path / "missing.rrd")
    assert not replay.running


def test_api_starts_and_stops_the_replay(replay, rrd):
    with TestClient(create_app(recordings_dir=rrd.parent, replay=replay), base_url="http://127.0.0.1") as client:
        r = client.post(f"/api/recordings/{rrd.name}/replay")
        assert r.status_code == 200
        body = r.json()
        assert body["running"] and body["name"] == rrd.name
        assert body["url"].startswith("http://127.0.0.1:") and body["url"] == replay.url
        assert client.get("/api/recordings/replay").json() == body
        pid = replay.pid
        assert client.post("/api/recordings/replay/stop").json()["running"] is False
        assert gone(pid)


def test_a_viewer_the_app_made_itself_ends_when_its_server_stops(rrd):
    """create_app without a replay owns one; a request that started it must not leave a rerun process behind."""
    from app.api_server import ApiServer
    from backend.api.trust import TrustPolicy

    server = ApiServer(lambda port: create_app(recordings_dir=rrd.parent, trust=TrustPolicy(port=port))).start()
    try:
        req = urllib.request.Request(f"{server.url}api/recordings/{rrd.name}/replay", method="POST")
        with NO_PROXY.open(req, timeout=60) as r:
            assert r.status == 200 and b'"running":true' in r.read()
        viewer = server.app.state.owned_replay
        pid = viewer.pid
        assert viewer.running
    finally:
        server.stop()
    assert gone(pid)
    server.stop()  # twice is harmless

