"""How the API reports a malformed request: FastAPI's 422 body plus a one-line ``message``."""

from __future__ import annotations

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse


def _validation_message(errors) -> str:
    parts = []
    for e in errors:
        msg = str(e.get("msg", "")).removeprefix("Value error, ")
        loc = [str(x) for x in e.get("loc", ()) if x != "body"]
        if loc and not msg.startswith(loc[-1]):
            msg = f"{'.'.join(loc)}: {msg}"
        parts.append(msg)
    return "; ".join(parts)


async def validation_error_handler(request: Request, exc: RequestValidationError) -> JSONResponse:
    """FastAPI's 422 body plus a one-line ``message``; offending inputs longer than 200 characters are elided (a
    payload of camera frames is not echoed back)."""
    errors = []
    for e in exc.errors():
        e = {k: v for k, v in e.items() if k != "ctx" or all(isinstance(x, (str, int, float)) for x in v.values())}
        if "input" in e and len(repr(e["input"])) > 200:
            e["input"] = "<elided>"
        errors.append(e)
    return JSONResponse(status_code=422, content={"detail": errors, "message": _validation_message(errors)})


def install_error_handlers(app: FastAPI) -> None:
    app.add_exception_handler(RequestValidationError, validation_error_handler)


__all__ = ["install_error_handlers", "validation_error_handler"]
