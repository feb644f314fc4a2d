"""The API's front door, one pure-ASGI middleware in front of every route (``backend/api/trust.py`` decides):

- 403 a Host that is not a loopback name with the bound port (DNS rebinding), or a foreign Origin (CSRF);
- 401 a mutating request (POST/PUT/PATCH/DELETE) without the token, when the server is exposed;
- 415 a mutating request whose body (or Content-Type) is not JSON — a browser form or ``text/plain`` post cannot
  reach a handler;
- 413 a body over ``max_body_bytes`` (by Content-Length, or counted as a chunked body arrives).

Each refusal is a JSON body ``{"detail": ..., "message": ...}`` like every other error of the API.
"""

from __future__ import annotations

import json

from backend.api.trust import TrustPolicy, presented_token

MUTATING = frozenset({"POST", "PUT", "PATCH", "DELETE"})


def is_json_type(content_type: str) -> bool:
    media = content_type.split(";", 1)[0].strip().lower()
    return media == "application/json" or (media.startswith("application/") and media.endswith("+json"))


async def send_error(send, status: int, message: str, headers: tuple = ()) -> None:
    body = json.dumps({"detail": message, "message": message}).encode()
    await send({"type": "http.response.start", "status": status,
                "headers": [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode()),
                            *headers]})
    await send({"type": "http.response.body", "body": body})


def _replay(body: bytes, receive):
    """A ``receive`` that gives ``body`` once, then waits on the real one (for the client's disconnect)."""
    sent = False

    async def replay():
        nonlocal sent
        if sent:
            return await receive()
        sent = True
        return {"type": "http.request", "body": body, "more_body": False}

    return replay


class TrustMiddleware:
    """Args:
    app: the ASGI app behind the door.
    policy: what is accepted (Host names and port, Origins, the token, the body limit).
    """

    def __init__(self, app, policy: TrustPolicy):
        self.app, self.policy = app, policy

    async def __call__(self, scope, receive, send):
        if scope["type"] not in ("http", "websocket"):
            return await self.app(scope, receive, send)
        headers = {k.decode("latin-1").lower(): v.decode("latin-1") for k, v in scope["headers"]}
        p = self.policy
        host = headers.get("host")
        err = p.host_error(host) or p.origin_error(headers.get("origin"), host)
        if err:
            return await send_error(send, 403, err)
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        method = scope["method"]
        if method in MUTATING and not p.token_ok(presented_token(headers)):
            return await send_error(send, 401, "this server is exposed beyond loopback: mutating requests need the "
                                               "token printed at start (header X-ICIVLA-Token or Authorization: "
                                               "Bearer)", ((b"www-authenticate", b"Bearer"),))
        length = headers.get("content-length")
        chunked = "chunked" in headers.get("transfer-encoding", "").lower()
        has_body = chunked or (length is not None and length.strip() != "0")
        if method in MUTATING and (has_body or "content-type" in headers) \
                and not is_json_type(headers.get("content-type", "")):
            got = headers.get("content-type", "none")
            return await send_error(send, 415, f"Content-Type {got!r} is not accepted: send application/json")
        if length is not None:
            try:
                too_big = int(length) > p.max_body_bytes
            except ValueError:
                return await send_error(send, 400, f"Content-Length {length!r} is not a number")
            if too_big:
                return await send_error(send, 413, self._too_big(int(length)))
        elif chunked:  # no declared length: read it here (the JSON handlers buffer it anyway), up to the limit
            chunks, n = [], 0
            while True:
                msg = await receive()
                if msg["type"] == "http.disconnect":
                    return
                n += len(msg.get("body", b""))
                if n > p.max_body_bytes:
                    return await send_error(send, 413, self._too_big(n, at_least=True))
                chunks.append(msg.get("body", b""))
                if not msg.get("more_body"):
                    break
            return await self.app(scope, _replay(b"".join(chunks), receive), send)
        return await self.app(scope, receive, send)

    def _too_big(self, n: int, at_least: bool = False) -> str:
        return (f"request body of {'more than ' if at_least else ''}{n} bytes is over the limit of "
                f"{self.policy.max_body_bytes} bytes (icivla serve --max-body-mb)")


__all__ = ["MUTATING", "TrustMiddleware", "is_json_type"]
