"""The trust boundary (``backend/api/trust.py``): loopback Host names only (DNS rebinding), same-origin or listed
Origins (CSRF), JSON bodies on mutating routes, the token of exposed mode, the body limit, the export quota — on the
API (a real uvicorn server on a real socket) and on viser's websocket (a real viser server)."""

from __future__ import annotations

import http.client
import json
import socket

import pytest
import viser
from websockets.sync.client import connect

from app.api_server import ApiServer, listening_socket
from app.viewer.ws_guard import guarded_viser
from backend.api import create_app
from backend.api.routers.exports import ExportQuota
from backend.api.trust import TOKEN_COOKIE, TrustPolicy
from backend.library import Library, LibraryConfig
from library_fixtures import cache_dir, cached_episode, variant, write_builder_files

TOKEN = "t" * 32


def request(port: int, method: str, path: str, body: bytes | None = None, **headers) -> tuple[int, dict, bytes]:
    """One raw HTTP request to 127.0.0.1:port with exactly these headers (Host included when given)."""
    conn = http.client.HTTPConnection("127.0.0.1", port, timeout=30)
    conn.putrequest(method, path, skip_host="Host" in headers, skip_accept_encoding=True)
    for k, v in headers.items():
        conn.putheader(k.replace("_", "-"), v)
    if body is not None and "Content_Length" not in headers and "Transfer_Encoding" not in headers:
        conn.putheader("Content-Length", str(len(body)))
    conn.endheaders(body)
    r = conn.getresponse()
    out = r.status, {k.lower(): v for k, v in r.getheaders()}, r.read()
    conn.close()
    return out


@pytest.fixture(scope="module")
def library(pytestconfig, tmp_path_factory):
    ep = variant(cached_episode(cache_dir(pytestconfig, tmp_path_factory), seed=0), "trust-a", frames=30)
    d = tmp_path_factory.mktemp("data")
    write_builder_files(d, [ep])
    lib = Library(LibraryConfig(data_dir=d))
    lib.add_episode(ep)
    return lib


def serve(library, **policy) -> ApiServer:
    quota = policy.pop("quota", None)
    return ApiServer(lambda port: create_app(library=library, recordings_dir=library.data_dir / "recordings",
                                             trust=TrustPolicy(port=port, **policy), export_quota=quota)).start()


@pytest.fixture(scope="module")
def api(library):
    server = serve(library, origins=("http://127.0.0.1:9999",), max_body_bytes=4096)
    yield server
    server.stop()


def test_only_loopback_host_names_with_the_bound_port(api):
    p = api.port
    for host in (f"127.0.0.1:{p}", f"localhost:{p}", f"[::1]:{p}", f"LOCALHOST:{p}"):
        assert request(p, "GET", "/healthz", Host=host)[0] == 200, host
    for host in ("evil.example", f"evil.example:{p}", f"127.0.0.1:{p + 1}", "127.0.0.1", f"localhost.:{p}",
                 f"127.0.0.1.evil.example:{p}", ""):
        status, headers, body = request(p, "GET", "/api/library/episodes", Host=host)
        assert status == 403 and headers["content-type"] == "application/json", (host, status)
        assert "Host" in json.loads(body)["message"]


def test_foreign_origins_are_refused_same_origin_and_listed_ones_pass(api):
    p, host = api.port, f"127.0.0.1:{api.port}"
    assert request(p, "GET", "/api/library/stats", Host=host, Origin=f"http://{host}")[0] == 200
    assert request(p, "GET", "/api/library/stats", Host=host, Origin="http://127.0.0.1:9999")[0] == 200
    for origin in ("http://evil.example", "null", f"http://localhost:{p}", "http://127.0.0.1:9998"):
        status, _, body = request(p, "GET", "/api/library/stats", Host=host, Origin=origin)
        assert status == 403 and "Origin" in json.loads(body)["message"], origin


def test_simple_cross_site_posts_cannot_reach_a_handler(api):
    """The CSRF of the issue: ``text/plain`` posts from a foreign page to recording/start and discard."""
    p, host = api.port, f"127.0.0.1:{api.port}"
    for path in ("/api/teleop/recording/start", "/api/teleop/recording/discard", "/api/library/export"):
        assert request(p, "POST", path, b"{}", Host=host, Origin="http://evil.example",
                       Content_Type="text/plain")[0] == 403
        assert request(p, "POST", path, b"{}", Host=host, Content_Type="text/plain")[0] == 415
        assert request(p, "POST", path, b"x=1", Host=host,
                       Content_Type="application/x-www-form-urlencoded")[0] == 415
    assert request(p, "POST", "/api/library/export", b'{"name": "x", "episode_ids": ["nope"]}', Host=host)[0] == 415
    assert request(p, "POST", "/api/library/export", b'{"episode_ids": ["nope"]}', Host=host,
                   Content_Type="application/json; charset=utf-8")[0] == 404


def test_bodies_over_the_limit_are_413(api):
    p, host = api.port, f"127.0.0.1:{api.port}"
    big = json.dumps({"episode_ids": ["x"] * 1000}).encode()
    status, _, body = request(p, "POST", "/api/library/export", big, Host=host, Content_Type="application/json")
    assert status == 413 and "4096" in json.loads(body)["message"]
    chunked = b"%x\r\n%s\r\n0\r\n\r\n" % (len(big), big)
    status, _, _ = request(p, "POST", "/api/library/export", chunked, Host=host, Content_Type="application/json",
                           Transfer_Encoding="chunked")
    assert status == 413
    small = b'{"episode_ids": ["nope"]}'
    assert request(p, "POST", "/api/library/export", b"%x\r\n%s\r\n0\r\n\r\n" % (len(small), small), Host=host,
                   Content_Type="application/json", Transfer_Encoding="chunked")[0] == 404
    assert request(p, "GET", "/healthz", big, Host=host)[0] == 413  # every route


def test_exposed_mode_needs_the_token_on_mutating_routes(library):
    server = serve(library, token=TOKEN, hosts=("192.0.2.7",))
    try:
        p, host = server.port, f"127.0.0.1:{server.port}"
        assert request(server.port, "GET", "/healthz", Host=f"192.0.2.7:{p}")[0] == 200
        assert request(p, "GET", "/api/library/episodes", Host=host)[0] == 200  # reads stay open
        body = b'{"episode_ids": ["nope"]}'
        status, headers, _ = request(p, "POST", "/api/library/export", body, Host=host,
                                     Content_Type="application/json")
        assert status == 401 and headers["www-authenticate"] == "Bearer"
        assert request(p, "POST", "/api/library/export", body, Host=host, Content_Type="application/json",
                       X_ICIVLA_Token="wrong" * 8)[0] == 401
        assert request(p, "POST", "/api/library/export", body, Host=host, Content_Type="application/json",
                       X_ICIVLA_Token=TOKEN)[0] == 404
        assert request(p, "DELETE", "/api/library/episodes/nope", Host=host, Authorization=f"Bearer {TOKEN}")[0] == 404
        spec = json.loads(request(p, "GET", "/openapi.json", Host=host)[2])
        assert "401" in spec["paths"]["/api/library/export"]["post"]["responses"]
    finally:
        server.stop()


def test_policy_for_a_non_loopback_bind_requires_a_token():
    assert TrustPolicy.for_bind("127.0.0.1", 8000).token is None
    assert TrustPolicy.for_bind("::1", 8000).token is None
    exposed = TrustPolicy.for_bind("0.0.0.0", 8000)
    assert exposed.exposed and len(exposed.token) >= 16 and exposed.host_error("anything:8000") is None
    lan = TrustPolicy.for_bind("192.0.2.7", 8000, token=TOKEN)
    assert lan.token == TOKEN and lan.host_error("192.0.2.7:8000") is None and lan.host_error("evil:8000")
    with pytest.raises(ValueError, match="16 characters"):
        TrustPolicy(token="short")


def test_exports_stop_at_the_quota(library):
    server = serve(library, quota=ExportQuota(max_exports=2))
    try:
        p, host = server.port, f"127.0.0.1:{server.port}"
        post = lambda name: request(p, "POST", "/api/library/export", json.dumps({"name": name}).encode(),  # noqa
                                    Host=host, Content_Type="application/json")
        assert post("q1")[0] == 200 and post("q2")[0] == 200
        status, _, body = post("q3")
        assert status == 409 and "quota" in json.loads(body)["message"]
        listing = json.loads(request(p, "GET", "/api/library/exports", Host=host)[2])
        assert sorted(e["name"] for e in listing["exports"]) == ["q1", "q2"] and listing["max_exports"] == 2
        assert request(p, "DELETE", "/api/library/exports/q1", Host=host)[0] == 200
        assert request(p, "DELETE", "/api/library/exports/q1", Host=host)[0] == 404
        assert post("q3")[0] == 200
    finally:
        server.stop()


def test_the_api_socket_sets_tcp_nodelay():
    s = listening_socket("127.0.0.1", 0)
    try:
        assert s.proto == socket.IPPROTO_TCP and s.getsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY) == 1
    finally:
        s.close()


# --- viser's websocket --------------------------------------------------------------------------------------------

UPGRADE = {"Upgrade": "websocket", "Connection": "Upgrade", "Sec_WebSocket_Version": "13",
           "Sec_WebSocket_Key": "dGhlIHNhbXBsZSBub25jZQ==", "Sec_WebSocket_Protocol": f"viser-v{viser.__version__}"}


@pytest.fixture(scope="module")
def viser_servers():
    with guarded_viser(TrustPolicy()):
        local = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    with guarded_viser(TrustPolicy(token=TOKEN)):
        exposed = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    yield local, exposed
    local.stop()
    exposed.stop()


def ws_connect(port: int, path: str = "/", **kw):
    return connect(f"ws://127.0.0.1:{port}{path}", subprotocols=[f"viser-v{viser.__version__}"], open_timeout=20,
                   **kw)


def test_viser_refuses_foreign_origins_and_hosts(viser_servers):
    local, _ = viser_servers
    p = local.get_port()
    assert request(p, "GET", "/", Host=f"127.0.0.1:{p}")[0] == 200
    assert request(p, "GET", "/", Host=f"evil.example:{p}")[0] == 403
    assert request(p, "GET", "/", Host=f"127.0.0.1:{p}", Origin="http://evil.example", **UPGRADE)[0] == 403
    assert request(p, "GET", "/", Host=f"evil.example:{p}", Origin=f"http://evil.example:{p}", **UPGRADE)[0] == 403
    with ws_connect(p, origin=f"http://127.0.0.1:{p}") as ws:  # the viser page's own origin
        assert ws.subprotocol == f"viser-v{viser.__version__}"
    with ws_connect(p) as ws:  # no Origin: not a browser
        assert ws.subprotocol


def test_exposed_viser_needs_the_token_on_its_websocket(viser_servers):
    _, exposed = viser_servers
    p = exposed.get_port()
    origin = f"http://127.0.0.1:{p}"
    assert request(p, "GET", "/", Host=f"127.0.0.1:{p}", Origin=origin, **UPGRADE)[0] == 401
    status, headers, _ = request(p, "GET", f"/?token={TOKEN}", Host=f"127.0.0.1:{p}")
    assert status == 200 and headers["set-cookie"].startswith(f"{TOKEN_COOKIE}={TOKEN};")
    assert "set-cookie" not in request(p, "GET", "/?token=wrong", Host=f"127.0.0.1:{p}")[1]
    with ws_connect(p, origin=origin, additional_headers={"Cookie": f"{TOKEN_COOKIE}={TOKEN}"}) as ws:
        assert ws.subprotocol
    with ws_connect(p, f"/?token={TOKEN}", origin=origin) as ws:
        assert ws.subprotocol
    assert request(p, "GET", "/?token=wrong", Host=f"127.0.0.1:{p}", Origin=origin, **UPGRADE)[0] == 401


def test_the_workbench_needs_a_token_only_beyond_loopback(monkeypatch, tmp_path):
    from app.serve import Workbench

    monkeypatch.setenv("ICIVLA_TOKEN", TOKEN)
    assert Workbench(data_dir=tmp_path).token is None  # loopback: no token, whatever the environment says
    assert Workbench(host="0.0.0.0", data_dir=tmp_path).token == TOKEN
    monkeypatch.delenv("ICIVLA_TOKEN")
    wb = Workbench(host="0.0.0.0", data_dir=tmp_path)
    assert wb.token and len(wb.token) >= 16 and wb.trust.host_error("box.lan:8000") is None
    assert Workbench(host="192.0.2.7", data_dir=tmp_path, token="u" * 20).trust.host_error("evil:8000")
