"""How the API reports an error: always JSON ``{"detail": ..., "message": "<one line>"}``, never a server path.

- 422: ``detail`` is the documented array of ``{loc, msg, type, input?, ctx?}`` (FastAPI's, made JSON-safe: NaN,
  ±Infinity and raw bytes in a rejected input are written as strings, long inputs are elided), also when a handler
  rejects a body the schema accepted (``unprocessable``);
- 404/405/409/…: ``detail`` is the reason; a 405 (and an OPTIONS) lists in ``Allow`` every method the path takes;
- anything unexpected is a 500 with the exception's type only (the traceback goes to the server log).
"""

from __future__ import annotations

import logging
import math
from pathlib import Path

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, Response
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.routing import Match, Mount

log = logging.getLogger(__name__)
MAX_INPUT_REPR = 200


def unprocessable(message: str, loc: tuple = ("body",)) -> RequestValidationError:
    """A 422 raised by a handler (``raise unprocessable("...")``), shaped like the validation 422s."""
    return RequestValidationError([{"type": "value_error", "loc": loc, "msg": message}])


def _json_safe(v):
    """``v`` with everything ``json.dumps(allow_nan=False)`` refuses turned into strings."""
    if isinstance(v, float):
        return v if math.isfinite(v) else repr(v)  # 'nan', 'inf', '-inf'
    if isinstance(v, (str, int, bool)) or v is None:
        return v
    if isinstance(v, (bytes, bytearray)):
        return bytes(v[:MAX_INPUT_REPR]).decode("utf-8", "replace")
    if isinstance(v, dict):
        return {str(k): _json_safe(x) for k, x in v.items()}
    if isinstance(v, (list, tuple, set)):
        return [_json_safe(x) for x in v]
    return str(v)


def _validation_message(errors) -> str:
    parts = []
    for e in errors:
        msg = str(e.get("msg", "")).removeprefix("Value error, ")
        loc = [str(x) for x in e.get("loc", ()) if x != "body"]
        if loc and not msg.startswith(loc[-1]):
            msg = f"{'.'.join(loc)}: {msg}"
        parts.append(msg)
    return "; ".join(parts) or "invalid request"


def _hide_paths(request: Request, text: str) -> str:
    for path, label in getattr(request.app.state, "hidden_paths", ()):
        text = text.replace(path, label)
    return text


async def validation_error_handler(request: Request, exc: RequestValidationError) -> JSONResponse:
    """FastAPI's 422 body plus a one-line ``message``; offending inputs longer than 200 characters are elided (a
    payload of camera frames is not echoed back)."""
    errors = []
    for e in exc.errors():
        e = {k: v for k, v in e.items() if k != "url"}
        if "input" in e:
            if isinstance(e["input"], (bytes, bytearray)) or len(repr(e["input"])) > MAX_INPUT_REPR:
                e["input"] = "<elided>"
        e = _json_safe(e)
        e["msg"] = _hide_paths(request, str(e.get("msg", "")))
        e.setdefault("loc", ["body"])
        errors.append(e)
    return JSONResponse(status_code=422, content={"detail": errors, "message": _validation_message(errors)})


def allowed_methods(request: Request) -> list[str]:
    """Every method some route of the app takes at this request's path (and OPTIONS, always): the
    router is asked once per method, since a path's methods may sit on several routes (GET and PATCH and DELETE of
    ``/api/library/episodes/{id}``) and Starlette's own 405 names only the first one's."""
    out = []
    for method in ("GET", "HEAD", "POST", "PUT", "PATCH", "DELETE"):
        probe = {**request.scope, "method": method}
        for route in request.app.router.routes:
            if isinstance(route, Mount):
                continue
            if route.matches(probe)[0] == Match.FULL:
                out.append(method)
                break
    return out + ["OPTIONS"]


async def http_error_handler(request: Request, exc: StarletteHTTPException) -> Response:
    headers = dict(exc.headers or {})
    if exc.status_code == 405:
        allow = allowed_methods(request)
        headers["Allow"] = ", ".join(allow)
        if request.method == "OPTIONS":  # the path exists: say what it takes
            return Response(status_code=204, headers=headers)
        detail = f"method {request.method} is not allowed here; allowed: {', '.join(allow)}"
    elif isinstance(exc.detail, str):
        detail = _hide_paths(request, exc.detail)
    else:
        detail = _json_safe(exc.detail)
    message = detail if isinstance(detail, str) else str(detail)
    if exc.status_code in (204, 304):
        return Response(status_code=exc.status_code, headers=headers)
    return JSONResponse(status_code=exc.status_code, content={"detail": detail, "message": message}, headers=headers)


async def server_error_handler(request: Request, exc: Exception) -> JSONResponse:
    log.error("unhandled error on %s %s", request.method, request.url.path, exc_info=exc)
    message = f"internal error ({type(exc).__name__}); the server log has the details"
    return JSONResponse(status_code=500, content={"detail": message, "message": message})


def install_error_handlers(app: FastAPI, hidden_paths: dict[str | Path, str] | None = None) -> None:
    """Args:
    hidden_paths: server directories → the label shown instead in error messages (e.g. the data dir →
        ``<data dir>``); longer paths are replaced first.
    """
    pairs = [(str(Path(p).resolve()), label) for p, label in (hidden_paths or {}).items()]
    pairs += [(str(p), label) for p, label in (hidden_paths or {}).items()]
    app.state.hidden_paths = sorted(set(pairs), key=lambda x: -len(x[0]))
    app.add_exception_handler(RequestValidationError, validation_error_handler)
    app.add_exception_handler(StarletteHTTPException, http_error_handler)
    app.add_exception_handler(Exception, server_error_handler)


__all__ = ["allowed_methods", "install_error_handlers", "unprocessable", "validation_error_handler"]
