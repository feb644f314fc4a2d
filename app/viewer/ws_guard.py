"""The trust boundary on viser's own server (HTTP page + websocket on one port): the same ``TrustPolicy`` as the API.

viser 1.1.1 has no hook for its websocket handshake: ``viser.infra.WebsockServer`` builds its server inside a
background thread with ``websockets.asyncio.server.serve(ws_handler, ..., process_request=viser_http_server)`` and
keeps both functions local. ``guarded_viser`` therefore wraps that one call for as long as a ``ViserServer`` is being
constructed (its constructor returns only once the port is bound): the wrapper passes viser's own
``process_request`` through a check that runs first on every request to that port —

- Host must be a loopback name with the port actually bound (DNS rebinding), on the page and on the websocket;
- a websocket upgrade with an Origin must be same-origin (or listed): a foreign page cannot open the socket. An
  upgrade without Origin (not a browser: a local script) passes, unless a token is required;
- exposed mode (a token): the upgrade must carry it — the ``icivla_token`` cookie (set when the page is opened as
  ``http://HOST:PORT/?token=...``), ``?token=`` on the socket URL, or the ``X-ICIVLA-Token`` / Bearer header.

Only a ``serve`` call whose handler is viser's is changed, and ``websockets.asyncio.server.serve`` is restored
before ``guarded_viser`` returns. Refusals are plain-text HTTP 403/401 answers to the handshake.

    with guarded_viser(TrustPolicy()):
        server = viser.ViserServer(host="127.0.0.1", port=0)
"""

from __future__ import annotations

import dataclasses
import http
import threading
from contextlib import contextmanager
from http.cookies import CookieError, SimpleCookie
from urllib.parse import parse_qs, urlsplit

import websockets.asyncio.server as ws_server

from backend.api.trust import TOKEN_COOKIE, TOKEN_QUERY, TrustPolicy, presented_token

_patch_lock = threading.Lock()
VISER_HANDLER_MODULE = "viser.infra._infra"


def _cookies(header: str | None) -> dict[str, str]:
    c = SimpleCookie()
    try:
        c.load(header or "")
    except CookieError:
        return {}
    return {k: m.value for k, m in c.items()}


def check_request(policy: TrustPolicy, port: int, request) -> tuple[int, str] | None:
    """(status, reason) refusing a request to viser's port ``port``, or None to let viser answer it."""
    p = dataclasses.replace(policy, port=port)
    host = request.headers.get("Host")
    err = p.host_error(host)
    if err:
        return 403, err
    if request.headers.get("Upgrade", "").lower() != "websocket":
        return None  # the page and its static files: public code, nothing to protect but the Host
    err = p.origin_error(request.headers.get("Origin"), host)
    if err:
        return 403, err
    query = {k: v[0] for k, v in parse_qs(urlsplit(request.path).query).items()}
    if not p.token_ok(presented_token(request.headers, _cookies(request.headers.get("Cookie")), query)):
        return 401, ("this viewer is exposed beyond loopback: open it as http://HOST:PORT/?token=<the token printed "
                     "at start>")
    return None


def _guard(policy: TrustPolicy, inner):
    def process_request(connection, request):
        port = connection.local_address[1]
        refused = check_request(policy, port, request)
        if refused:
            status, reason = refused
            return connection.respond(http.HTTPStatus(status), reason + "\n")
        response = inner(connection, request) if inner is not None else None
        token = {k: v[0] for k, v in parse_qs(urlsplit(request.path).query).items()}.get(TOKEN_QUERY)
        if response is not None and policy.token is not None and policy.token_ok(token):
            # the page was opened with the right ?token=: its websocket upgrade will carry the cookie
            response.headers["Set-Cookie"] = f"{TOKEN_COOKIE}={token}; Path=/; HttpOnly; SameSite=Strict"
        return response

    return process_request


@contextmanager
def guarded_viser(policy: TrustPolicy):
    """While inside, a ``viser.ViserServer`` constructed in this block serves behind ``policy``."""
    original = ws_server.serve

    def serve(handler, *args, **kwargs):
        if getattr(handler, "__module__", None) == VISER_HANDLER_MODULE:
            kwargs["process_request"] = _guard(policy, kwargs.get("process_request"))
        return original(handler, *args, **kwargs)

    with _patch_lock:
        ws_server.serve = serve
        try:
            yield
        finally:
            ws_server.serve = original


__all__ = ["check_request", "guarded_viser"]
