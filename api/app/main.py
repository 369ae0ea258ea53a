"""The app factory: `create_app(settings)` wires settings, Redis, routers and error handlers."""

from __future__ import annotations

import logging
from contextlib import asynccontextmanager

from fastapi import FastAPI
from fastapi.middleware.cors import CORSMiddleware
from fastapi.responses import HTMLResponse
from fastapi.staticfiles import StaticFiles
from fastapi_offline import FastAPIOffline

from api.app.context import Context
from api.app.errors import (
    NotFound,
    PlainTooLargeAsProblem,
    all_problem_types,
    register_error_handlers,
)
from api.app.guards import RequestOrigins, ResponseHeaders
from api.app.metrics import FarmMetrics
from api.app.routers import dashboard, events, health, jobs, results, scenes, workers
from api.app.settings import ApiSettings
from worker.report.figures import STATIC

log = logging.getLogger("hiviz.api")

DESCRIPTION = """Upload scenes, submit animation jobs to the hiviz render farm, follow them live
and download their frames, depth-complexity images and per-window timings.

Authenticate with `Authorization: Bearer <token>` (`hiviz token create --tenant NAME`). Errors are
`application/problem+json` (RFC 9457); each `type` is described under `/problems/`."""


def create_app(settings: ApiSettings | None = None) -> FastAPI:
    settings = settings or ApiSettings()
    ctx = Context(settings)
    ctx.metrics = FarmMetrics(ctx)

    @asynccontextmanager
    async def lifespan(app: FastAPI):
        if settings.no_auth:
            log.warning("hiviz API in single-user mode: no authentication, loopback only")
        yield
        await ctx.aclose()

    # FastAPIOffline: /docs and /redoc from files installed with the package (Swagger UI 5,
    # which reads OpenAPI 3.1), not from a CDN a farm without internet cannot reach.
    # redirect_slashes off: the redirect's Location took whatever Host the request gave.
    app = FastAPIOffline(title="hiviz", version="1", description=DESCRIPTION, lifespan=lifespan,
                         redirect_slashes=False, max_body_size=settings.max_json_bytes,
                         openapi_tags=[{"name": t} for t in (
                             "scenes", "jobs", "results", "events", "workers", "health", "dashboard")])
    app.state.ctx = ctx
    register_error_handlers(app)
    build_stack = app.build_middleware_stack  # the body limit and the origin checks sit outside every handler
    app.build_middleware_stack = lambda: ResponseHeaders(RequestOrigins(
        PlainTooLargeAsProblem(build_stack(), settings.max_json_bytes),
        no_auth=settings.no_auth, cors_origins=settings.cors_origins))
    if settings.cors_origins:
        app.add_middleware(CORSMiddleware, allow_origins=settings.cors_origins,
                           allow_methods=["*"], allow_headers=["*"],
                           expose_headers=["Location", "Retry-After", "ETag", "Content-Range"])
    for module in (scenes, jobs, results, events, workers, health, dashboard):
        app.include_router(module.router)
    app.mount("/static", StaticFiles(directory=STATIC), name="static")

    app.openapi = lambda: _openapi(app)
    problems = {cls.slug: cls for cls in all_problem_types()}

    @app.get("/problems/{slug}", response_class=HTMLResponse, include_in_schema=False)
    def problem_type(slug: str) -> str:
        cls = problems.get(slug)
        if cls is None:
            raise NotFound(f"no problem type {slug}")
        return (f"<!doctype html><title>{cls.title}</title><h1>{cls.title}</h1>"
                f"<p>HTTP {cls.status}. {(cls.__doc__ or '').strip()}</p>")

    return app


def _openapi(app: FastAPI) -> dict:
    """FastAPI's schema, with errors documented as they are sent: `application/problem+json`
    (validation errors with their field paths), and 401 on every operation that needs a token."""
    if app.openapi_schema:
        return app.openapi_schema
    from fastapi.openapi.utils import get_openapi

    from api.app.errors import PROBLEM_JSON
    from api.app.schemas import Problem, ValidationProblem

    schema = get_openapi(title=app.title, version=app.version, description=app.description,
                         routes=app.routes, tags=app.openapi_tags)
    components = schema.setdefault("components", {}).setdefault("schemas", {})
    for model in (Problem, ValidationProblem):
        components[model.__name__] = model.model_json_schema(
            ref_template="#/components/schemas/{model}")
    ref = {"$ref": "#/components/schemas/Problem"}
    for operations in schema.get("paths", {}).values():
        for op in operations.values():
            responses = op.setdefault("responses", {})
            if op.get("security"):
                responses.setdefault("401", {"description": "missing or unknown bearer token"})
            for code, response in responses.items():
                if not code.isdigit() or int(code) < 400:
                    continue
                content = response.pop("content", {}) or {}
                body = content.get("application/json", {}).get("schema") or ref
                if code == "422":
                    body = {"$ref": "#/components/schemas/ValidationProblem"}
                response["content"] = {PROBLEM_JSON: {"schema": body}}
    for unused in ("HTTPValidationError", "ValidationError"):
        components.pop(unused, None)
    app.openapi_schema = schema
    return schema
