"""Errors as RFC 9457 problem documents (`application/problem+json`).

One base class carries the HTTP status and a stable problem `type`; routers raise subclasses and
`register_error_handlers` turns every error (ours, FastAPI's validation errors, Starlette's 404 and
405, anything unexpected) into the same shape. Each type is a relative URI under `/problems/`,
which serves a short description of it.
"""

from __future__ import annotations

import logging
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException

log = logging.getLogger("hiviz.api")
PROBLEM_JSON = "application/problem+json"
PROBLEM_BASE = "/problems/"


class ApiError(Exception):
    """Base of every error the API answers with; subclasses fix status, slug and title."""

    status = 500
    slug = "internal-error"
    title = "Internal error"

    def __init__(self, detail: str, *, headers: dict[str, str] | None = None, **extra: Any):
        super().__init__(detail)
        self.detail = detail
        self.headers = headers or {}
        self.extra = extra


class Unauthorized(ApiError):
    status, slug, title = 401, "unauthorized", "Missing or unknown bearer token"


class Forbidden(ApiError):
    status, slug, title = 403, "forbidden", "Refused where it comes from"


class NotFound(ApiError):
    status, slug, title = 404, "not-found", "No such resource"


class ResultNotReady(ApiError):
    status, slug, title = 404, "result-not-ready", "The result is not there (yet)"


class Conflict(ApiError):
    status, slug, title = 409, "conflict", "The resource's state does not allow this"


class IdempotencyKeyReused(ApiError):
    status, slug, title = 409, "idempotency-key-reused", "Idempotency-Key reused with another request"


class PayloadTooLarge(ApiError):
    status, slug, title = 413, "payload-too-large", "Request body over the limit"


class UnsupportedMediaType(ApiError):
    status, slug, title = 415, "unsupported-media-type", "Unsupported Content-Type"


class RangeNotSatisfiable(ApiError):
    status, slug, title = 416, "range-not-satisfiable", "Range outside the file"


class InvalidRequest(ApiError):
    status, slug, title = 422, "validation-error", "The request is not valid"


class SceneRejected(ApiError):
    status, slug, title = 422, "scene-rejected", "The scene bundle was refused"


class SceneNotReady(ApiError):
    status, slug, title = 422, "scene-not-ready", "The scene cannot be rendered"


class TooManyJobs(ApiError):
    status, slug, title = 429, "too-many-jobs", "Too many jobs in flight for this tenant"


class TooManyStreams(ApiError):
    status, slug, title = 429, "too-many-streams", "Too many event streams open"


class Unavailable(ApiError):
    status, slug, title = 503, "unavailable", "A service the API needs is unreachable"


def all_problem_types() -> list[type[ApiError]]:
    seen, out = set(), []
    stack = [ApiError]
    while stack:
        cls = stack.pop(0)
        if cls.slug not in seen:
            seen.add(cls.slug)
            out.append(cls)
        stack.extend(cls.__subclasses__())
    out.append(_MethodNotAllowed)
    return out


class _MethodNotAllowed(ApiError):
    status, slug, title = 405, "method-not-allowed", "Method not allowed"


def problem_response(status: int, slug: str, title: str, detail: str, instance: str,
                     headers: dict[str, str] | None = None, **extra: Any) -> JSONResponse:
    body = {"type": PROBLEM_BASE + slug, "title": title, "status": status, "detail": detail,
            "instance": instance, **extra}
    return JSONResponse(body, status_code=status, headers=headers, media_type=PROBLEM_JSON)


def _error_path(loc: tuple | list) -> str:
    """`body.camera.keys[1].time` from FastAPI's loc tuple."""
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += ("." if out else "") + str(part)
    return out


def validation_errors(errors: list[dict]) -> list[dict[str, Any]]:
    out = []
    for e in errors:
        loc = list(e.get("loc", ()))
        # pydantic reports errors raised in validators with a "Value error, " prefix
        msg = str(e.get("msg", "")).removeprefix("Value error, ")
        out.append({"path": _error_path(loc), "loc": loc, "message": msg,
                    "type": e.get("type", "")})
    return out


class PlainTooLargeAsProblem:
    """ASGI wrapper: Starlette's request-body limit (FastAPI's `max_body_size`) answers 413 in
    plain text ("Content Too Large") before any handler runs, from Content-Length; every other
    error of the API is application/problem+json. Uploads check their own limit, so a plain 413
    is the JSON body limit."""

    def __init__(self, app, limit: int):
        self.app, self.limit = app, limit

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        replaced = False

        async def send_problem(message):
            nonlocal replaced
            if message["type"] == "http.response.start" and message["status"] == 413:
                content_type = dict(message.get("headers", [])).get(b"content-type", b"")
                if content_type.startswith(b"text/plain"):
                    replaced = True
                    response = problem_response(
                        413, PayloadTooLarge.slug, PayloadTooLarge.title,
                        f"a JSON request body is at most {self.limit:,} bytes (HIVIZ_MAX_JSON_BYTES)",
                        scope.get("path", ""))
                    return await response(scope, receive, send)
            if not replaced:
                await send(message)

        await self.app(scope, receive, send_problem)


def register_error_handlers(app: FastAPI) -> None:
    @app.exception_handler(ApiError)
    async def _api_error(request: Request, exc: ApiError):
        return problem_response(exc.status, exc.slug, exc.title, exc.detail, request.url.path,
                                exc.headers, **exc.extra)

    @app.exception_handler(RequestValidationError)
    async def _validation(request: Request, exc: RequestValidationError):
        errors = validation_errors(list(exc.errors()))
        detail = "; ".join(f"{e['path']}: {e['message']}" for e in errors) or "invalid request"
        if _is_page(request):  # a dashboard URL typed or linked wrong: a page, not JSON
            from api.app.routers.dashboard import error_page

            return error_page(request, 422, InvalidRequest.title, detail)
        return problem_response(422, InvalidRequest.slug, InvalidRequest.title, detail,
                                request.url.path, errors=_json_safe(errors))

    @app.exception_handler(StarletteHTTPException)
    async def _http(request: Request, exc: StarletteHTTPException):
        slug, title = {404: (NotFound.slug, NotFound.title),
                       405: (_MethodNotAllowed.slug, _MethodNotAllowed.title),
                       413: (PayloadTooLarge.slug, PayloadTooLarge.title)}.get(
            exc.status_code, ("http-error", "HTTP error"))
        detail = exc.detail if isinstance(exc.detail, str) else title
        return problem_response(exc.status_code, slug, title, detail, request.url.path,
                                dict(exc.headers or {}))

    @app.exception_handler(Exception)
    async def _unexpected(request: Request, exc: Exception):
        log.exception("unhandled error on %s %s", request.method, request.url.path)
        if _is_redis_down(exc):
            return problem_response(503, Unavailable.slug, Unavailable.title,
                                    f"Redis unreachable: {exc}", request.url.path)
        return problem_response(500, ApiError.slug, ApiError.title,
                                f"{type(exc).__name__} (see the server log)", request.url.path)


def _is_page(request: Request) -> bool:
    """A browser asking for a dashboard page (not the JSON API, its docs or static files)."""
    path = request.url.path
    return (not path.startswith(("/v1/", "/static/", "/docs", "/openapi", "/healthz", "/readyz", "/metrics"))
            and "text/html" in request.headers.get("accept", ""))


def _is_redis_down(exc: Exception) -> bool:
    import redis

    return isinstance(exc, redis.exceptions.ConnectionError)


def _json_safe(value: Any) -> Any:
    if isinstance(value, dict):
        return {str(k): _json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(v) for v in value]
    if isinstance(value, (str, int, float, bool)) or value is None:
        return value
    return str(value)
