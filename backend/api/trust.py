"""Who may talk to the workbench: the trust boundary shared by the API middleware (``backend/api/middleware.py``) and
the viser websocket guard (``app/viewer/ws_guard.py``).

By default the workbench is local-only and must stay so against the operator's own browser:
- **Host** must name a loopback address (``127.0.0.1``, ``localhost``, ``[::1]``) and the bound port, so a
  DNS-rebinding page (``http://evil.example:8000`` resolving to 127.0.0.1) is refused;
- **Origin**, when a browser sends one, must be the server's own (same-origin) or a listed one, so a foreign page
  cannot drive it (CSRF) nor open the viser websocket;
- bound to a non-loopback address (``icivla serve --host 0.0.0.0``), a **token** is required on every mutating request
  and on the viser websocket.

    policy = TrustPolicy(port=8000)
    policy.host_error("evil.example:8000")      # "Host 'evil.example:8000' is not accepted: ..."
    policy.origin_error("http://evil.example", "127.0.0.1:8000")
"""

from __future__ import annotations

import hmac
import ipaddress
import secrets
from dataclasses import dataclass

LOOPBACK_NAMES = ("127.0.0.1", "localhost", "[::1]")
TOKEN_HEADER = "X-ICIVLA-Token"  # or "Authorization: Bearer <token>"
TOKEN_COOKIE = "icivla_token"  # set by the viser page opened with ?token=..., sent with its websocket upgrade
TOKEN_QUERY = "token"
TOKEN_ENV = "ICIVLA_TOKEN"
DEFAULT_MAX_BODY_BYTES = 64 * 1024 * 1024
ANY_HOST = "*"


def is_loopback(host: str) -> bool:
    """Whether a bind address (``127.0.0.1``, ``::1``, ``localhost``) reaches only this machine."""
    host = host.strip("[]").lower()
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def new_token() -> str:
    return secrets.token_urlsafe(24)


def split_host(host: str) -> tuple[str, int | None]:
    """``"127.0.0.1:8000"`` → ``("127.0.0.1", 8000)``; ``"[::1]"`` → ``("[::1]", None)``; lower-cased name."""
    host = host.strip().lower()
    if host.startswith("["):
        name, _, rest = host.partition("]")
        name += "]"
        port = rest[1:] if rest.startswith(":") else ""
    else:
        name, _, port = host.rpartition(":") if ":" in host else (host, "", "")
    if port and not port.isdigit():
        raise ValueError(host)
    return name, int(port) if port else None


@dataclass(frozen=True)
class TrustPolicy:
    """Args:
    port: the port the server is bound to, which the Host header must name (None: any port, for in-process
        clients such as FastAPI's TestClient on ``http://127.0.0.1``).
    hosts: Host names accepted besides the loopback ones (exposed mode: the address bound, or names given with
        ``--allow-host``); ``"*"`` accepts any Host (bound to a wildcard address: the token is the boundary then).
    origins: Origins (``scheme://host[:port]``) accepted besides same-origin, e.g. the viser UI's.
    token: when set, required on every mutating request (``X-ICIVLA-Token`` or ``Authorization: Bearer``) and on the
        viser websocket (cookie, ``?token=`` or the same headers).
    max_body_bytes: request bodies above this are refused with 413.
    """

    port: int | None = None
    hosts: tuple[str, ...] = ()
    origins: tuple[str, ...] = ()
    token: str | None = None
    max_body_bytes: int = DEFAULT_MAX_BODY_BYTES

    def __post_init__(self):
        if self.max_body_bytes < 1:
            raise ValueError(f"max_body_bytes must be >= 1, got {self.max_body_bytes}")
        if self.token is not None and len(self.token) < 16:
            raise ValueError("a token must be at least 16 characters (icivla serve generates one if none is given)")

    @classmethod
    def for_bind(cls, host: str, port: int | None, *, token: str | None = None, hosts=(), origins=(),
                 max_body_bytes: int = DEFAULT_MAX_BODY_BYTES) -> "TrustPolicy":
        """The policy of a server bound to ``host``: loopback → no token needed; anything else → a token (the one
        given, else a new one) and the bound address (or, for a wildcard address, any Host) accepted."""
        if is_loopback(host):
            return cls(port, tuple(hosts), tuple(origins), token, max_body_bytes)
        wildcard = host in ("0.0.0.0", "::", "")
        extra = (ANY_HOST,) if wildcard else (host if ":" not in host else f"[{host}]",)
        return cls(port, (*extra, *hosts), tuple(origins), token or new_token(), max_body_bytes)

    @property
    def exposed(self) -> bool:
        return self.token is not None

    def _names(self) -> tuple[str, ...]:
        return (*LOOPBACK_NAMES, *(h.lower() for h in self.hosts))

    def host_error(self, host: str | None) -> str | None:
        """Why the Host header ``host`` is refused, or None."""
        if ANY_HOST in self.hosts:
            return None
        try:
            name, port = split_host(host or "")
        except ValueError:
            name, port = "", None
        port_ok = self.port is None or (port or 80) == self.port
        if name in self._names() and port_ok:
            return None
        where = f" on port {self.port}" if self.port is not None else ""
        return (f"Host {host!r} is not accepted: this server answers only to {', '.join(self._names())}{where} "
                "(a guard against DNS rebinding; `icivla serve --allow-host NAME` adds a name)")

    def origin_error(self, origin: str | None, host: str | None) -> str | None:
        """Why a request with this Origin (None: no Origin header, e.g. curl) to this Host is refused, or None."""
        if origin is None:
            return None
        o = origin.strip().lower().rstrip("/")
        if host and o in (f"http://{host.lower()}", f"https://{host.lower()}"):
            return None
        if o in (x.lower().rstrip("/") for x in self.origins):
            return None
        return (f"Origin {origin!r} is not accepted: only same-origin requests"
                f"{' or ' + ', '.join(self.origins) if self.origins else ''} may use this server "
                "(`icivla serve --allow-origin URL` lists another)")

    def token_ok(self, presented: str | None) -> bool:
        if self.token is None:
            return True
        return presented is not None and hmac.compare_digest(presented.encode(), self.token.encode())


def presented_token(headers, cookies: dict[str, str] | None = None, query: dict[str, str] | None = None) -> str | None:
    """The token a request carries: ``X-ICIVLA-Token``, ``Authorization: Bearer``, the cookie, or ``?token=``.
    ``headers``: a mapping with ``.get`` (case-insensitive, or with lower-case keys)."""
    t = headers.get(TOKEN_HEADER) or headers.get(TOKEN_HEADER.lower())
    if t:
        return t
    auth = headers.get("authorization") or headers.get("Authorization") or ""
    if auth.lower().startswith("bearer "):
        return auth[7:].strip()
    if cookies and cookies.get(TOKEN_COOKIE):
        return cookies[TOKEN_COOKIE]
    if query and query.get(TOKEN_QUERY):
        return query[TOKEN_QUERY]
    return None


__all__ = ["DEFAULT_MAX_BODY_BYTES", "LOOPBACK_NAMES", "TOKEN_COOKIE", "TOKEN_ENV", "TOKEN_HEADER", "TOKEN_QUERY",
           "TrustPolicy", "is_loopback", "new_token", "presented_token", "split_host"]
