"""What the OpenAPI document says about errors: the two error bodies, the per-route ``responses=`` entries, and the
responses every route shares (the trust middleware's 400/403/413, and 401/415 on mutating routes).

    @router.get("/episodes/{episode_id}", responses=errors(404))
"""

from __future__ import annotations

from typing import Any

from fastapi import FastAPI
from pydantic import BaseModel, Field

from backend.api.middleware import MUTATING


class ErrorBody(BaseModel):
    detail: str = Field(description="what is wrong")
    message: str = Field(description="the same, one line")


class ValidationItem(BaseModel):
    loc: list[str | int] = Field(description="where: 'body', 'query', 'path', then field names and indices")
    msg: str
    type: str
    input: Any = Field(None, description="the rejected value (long values elided; NaN/±Infinity as strings)")
    ctx: dict[str, Any] | None = None


class ValidationErrorBody(BaseModel):
    detail: list[ValidationItem]
    message: str = Field(description="every item's loc and msg on one line")


DESCRIPTIONS = {
    400: "Malformed request framing (e.g. a Content-Length that is not a number)",
    401: "Only when the server is exposed beyond loopback: the token is missing or wrong",
    403: "Host is not a loopback name with the bound port, or the Origin is foreign",
    404: "Unknown id or name",
    409: "Conflicts with the current state",
    413: "Request body over the limit (64 MiB by default)",
    415: "Body or Content-Type is not JSON",
    422: "Malformed or inconsistent input (detail: one item per problem)",
    503: "A required service is unavailable",
    504: "The session did not answer in time",
}


def errors(*codes: int, **why: str) -> dict[int | str, dict[str, Any]]:
    """``responses=`` entries for ``codes``; ``why`` overrides a description (``why={409: ...}`` via
    ``errors(409, e409="...")``)."""
    out: dict[int | str, dict[str, Any]] = {}
    for c in codes:
        model = ValidationErrorBody if c == 422 else ErrorBody
        out[c] = {"model": model, "description": why.get(f"e{c}", DESCRIPTIONS.get(c, "Error"))}
    return out


def document_shared_responses(app: FastAPI) -> None:
    """Make ``app.openapi()`` list on every operation the responses the middleware can give (400, 403, 413; and 401,
    415 on mutating ones), and give every 422 the ``ValidationErrorBody`` schema (FastAPI's default one included)."""
    build = app.openapi

    def openapi() -> dict:
        if app.openapi_schema is not None:
            return app.openapi_schema
        spec = build()
        schemas = spec.setdefault("components", {}).setdefault("schemas", {})
        for model in (ErrorBody, ValidationItem, ValidationErrorBody):
            js = model.model_json_schema(ref_template="#/components/schemas/{model}")
            schemas.update(js.pop("$defs", {}))
            schemas[model.__name__] = js
        schemas.pop("HTTPValidationError", None)
        schemas.pop("ValidationError", None)
        for methods in spec.get("paths", {}).values():
            for method, op in methods.items():
                responses = op.setdefault("responses", {})
                codes = [400, 403, 413] + ([401, 415] if method.upper() in MUTATING else [])
                if op.get("parameters") or op.get("requestBody"):
                    codes.append(422)
                for code in codes:
                    model = ValidationErrorBody if code == 422 else ErrorBody
                    entry = responses.setdefault(str(code), {"description": DESCRIPTIONS[code]})
                    entry["content"] = {"application/json": {"schema": {
                        "$ref": f"#/components/schemas/{model.__name__}"}}}
        app.openapi_schema = spec
        return spec

    app.openapi = openapi


__all__ = ["ErrorBody", "ValidationErrorBody", "ValidationItem", "document_shared_responses", "errors"]
