"""The dashboard: server-rendered pages (jobs, a job, scenes, workers, login) over the same
services as the JSON API, live through the job's event stream."""

from __future__ import annotations

import datetime as dt
from dataclasses import asdict
from functools import lru_cache
from pathlib import Path
from typing import Annotated

from fastapi import APIRouter, Form, Query, Request
from fastapi.responses import HTMLResponse, RedirectResponse, Response

from api.app import jobs as job_svc
from api.app import scenes as scene_svc
from api.app.auth import COOKIE, tenant_for
from api.app.context import Context
from api.app.deps import CtxDep
from api.app.errors import ApiError, Unauthorized
from api.app.routers.workers import worker_list
from api.app.schemas import JobState
from worker.report.figures import environment, job_view
from worker.storage import JobStore, frame_name

router = APIRouter(tags=["dashboard"], include_in_schema=False)
# The dashboard's own pages; the job page and its base are the report's (worker/report).
TEMPLATES = Path(__file__).resolve().parents[1] / "templates"
MAX_FRAMES_READ = 240  # frames whose timing and stats a live page reads up front
COOKIE_DAYS = 30


@lru_cache(maxsize=1)
def _env():
    env = environment(TEMPLATES)
    env.filters["timestamp"] = lambda t: dt.datetime.fromtimestamp(float(t)).strftime(
        "%Y-%m-%d %H:%M:%S")
    return env


def page(ctx: Context, name: str, status: int = 200, **values) -> HTMLResponse:
    html = _env().get_template(name).render(standalone=False, live=True,
                                            no_auth=ctx.settings.no_auth, **values)
    # A tenant's pages are not kept: Back after logging out must not show them again.
    return HTMLResponse(html, status_code=status, headers={"Cache-Control": "no-store"})


def _tenant_or_login(request: Request, ctx: Context) -> str | Response:
    try:
        return tenant_for(request, ctx, None)
    except Unauthorized:
        target = request.url.path + (f"?{request.url.query}" if request.url.query else "")
        return RedirectResponse(f"/login?next={target}", status_code=303)


def error_page(request: Request, status: int, title: str, detail: str) -> HTMLResponse:
    """The error page for a request that never reached its route (bad query parameters)."""
    return page(request.app.state.ctx, "error.html.j2", status, title=title, detail=detail, tenant=None)


def _error_page(ctx: Context, tenant: str, exc: ApiError) -> HTMLResponse:
    return page(ctx, "error.html.j2", exc.status, title=exc.title, detail=exc.detail,
                tenant=tenant)


@router.get("/", response_class=HTMLResponse)
def jobs_page(request: Request, ctx: CtxDep, state: Annotated[JobState | None, Query()] = None):
    tenant = _tenant_or_login(request, ctx)
    if isinstance(tenant, Response):
        return tenant
    return page(ctx, "jobs.html.j2", jobs=job_svc.list_jobs(ctx, tenant, state, 200, 0),
                state=state, tenant=tenant, nav="jobs")


@router.get("/jobs/{job_id}", response_class=HTMLResponse)
def job_page(request: Request, job_id: str, ctx: CtxDep,
             frame: Annotated[int | None, Query(ge=0)] = None):
    tenant = _tenant_or_login(request, ctx)
    if isinstance(tenant, Response):
        return tenant
    try:
        view = job_page_view(ctx, tenant, job_id, frame)
    except ApiError as exc:
        return _error_page(ctx, tenant, exc)
    return page(ctx, "job.html.j2", v=view, tenant=tenant, nav="jobs")


def job_page_view(ctx: Context, tenant: str, job_id: str, selected: int | None) -> dict:
    job = job_svc.owned_job(ctx, tenant, job_id)
    out = job_svc.job_out(ctx, job_id, job)
    plan = ctx.plan(job_id)
    store = JobStore.for_job(job.get("storage_url") or ctx.storage_url, job_id,
                             ctx.farm.settings.storage_options).storage
    assembled = [f.frame for f in out.progress.frames if f.assembled]
    top = set(store.listdir(""))
    record = {"id": job_id, "state": out.state, "reason": out.reason, "spec": out.spec}
    if out.state == "finished" and "windows.json" in top:
        windows = store.read_json("windows.json")
        if "job.json" in top:
            record["timing"] = store.read_json("job.json").get("timing", {})
    else:
        wanted = assembled[:MAX_FRAMES_READ]
        if selected in assembled and selected not in wanted:
            wanted.append(selected)
        timing = set(store.listdir("timing"))
        records = [r for f in wanted if f"{frame_name(f)}.json" in timing
                   for r in store.read_json(f"timing/{frame_name(f)}.json")]
        windows = {"width": plan.width, "height": plan.height, "window_size": plan.window_size,
                   "windows": records}
    stats_names = set(store.listdir("stats"))
    stats = [store.read_json(f"stats/{frame_name(f)}.json") for f in assembled[:MAX_FRAMES_READ]
             if f"{frame_name(f)}.json" in stats_names]
    base = f"/v1/jobs/{job_id}"
    return job_view(record, windows, stats, frames=list(plan.frames),
                    grid=[{"index": w.index, **{k: v for k, v in asdict(w).items() if k != "index"}}
                          for w in plan.windows],
                    selected=selected, assembled=assembled, link=lambda rel: f"{base}/{rel}",
                    api=base, progress=out.progress.model_dump(), eta=out.eta_seconds)


@router.get("/scenes", response_class=HTMLResponse)
def scenes_page(request: Request, ctx: CtxDep):
    tenant = _tenant_or_login(request, ctx)
    if isinstance(tenant, Response):
        return tenant
    scenes = [scene_svc.scene_out(ctx, s) for s in ctx.records.scenes(tenant)]
    return page(ctx, "scenes.html.j2", scenes=scenes, tenant=tenant, nav="scenes")


@router.get("/workers", response_class=HTMLResponse)
def workers_page(request: Request, ctx: CtxDep):
    tenant = _tenant_or_login(request, ctx)
    if isinstance(tenant, Response):
        return tenant
    return page(ctx, "workers.html.j2", workers=worker_list(ctx, tenant), tenant=tenant,
                nav="workers")


def _safe_next(target: str | None) -> str:
    return target if target and target.startswith("/") and not target.startswith("//") else "/"


@router.get("/login", response_class=HTMLResponse)
def login_page(ctx: CtxDep, next: Annotated[str | None, Query(max_length=2000)] = None):
    if ctx.settings.no_auth:
        return RedirectResponse(_safe_next(next), status_code=303)
    return page(ctx, "login.html.j2", next=_safe_next(next), error=None, tenant=None)


@router.post("/login", response_class=HTMLResponse)
def login(request: Request, ctx: CtxDep, token: Annotated[str, Form(max_length=200)],
          next: Annotated[str | None, Form(max_length=2000)] = None):
    if ctx.records.tenant_of(token.strip()) is None:
        return page(ctx, "login.html.j2", 401, next=_safe_next(next),
                    error="That token is unknown or revoked.", tenant=None)
    response = RedirectResponse(_safe_next(next), status_code=303)
    response.set_cookie(COOKIE, token.strip(), max_age=COOKIE_DAYS * 86400, httponly=True,
                        samesite="strict", secure=request.url.scheme == "https", path="/")
    return response


@router.post("/logout")
def logout():
    response = RedirectResponse("/login", status_code=303)
    response.delete_cookie(COOKIE, path="/")
    return response
