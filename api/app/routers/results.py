"""`/v1/jobs/{id}/...` result files: frames, depth-complexity images, stats, window timings and
the archive, with ETags and byte ranges. Names are built from validated numbers, never taken
from the client, and served only when they are in the job's listing."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Path, Request
from fastapi.responses import Response

from api.app.deps import CtxDep, TenantDep
from api.app.errors import NotFound
from api.app.files import file_response, require_listed
from api.app.jobs import owned_job
from api.app.schemas import Problem
from renderer.camera_path import MAX_FRAME_NUMBER
from worker.storage import JobStore, frame_name

router = APIRouter(prefix="/v1/jobs/{job_id}", tags=["results"])
Frame = Annotated[int, Path(ge=0, le=MAX_FRAME_NUMBER, description="frame number")]
_FILE = {200: {"content": {"application/octet-stream": {}},
               "description": "the file (206 with a Range header)"},
         206: {"description": "the requested byte range"},
         304: {"description": "not modified (If-None-Match)"},
         404: {"model": Problem, "description": "no such job, or the file is not written yet"},
         416: {"model": Problem, "description": "range outside the file"}}


def _serve(request: Request, ctx, tenant: str, job_id: str, rel: str, media: str,
           when: str, download: str | None = None, frame: int | None = None) -> Response:
    job = owned_job(ctx, tenant, job_id)
    if frame is not None:
        frames = ctx.plan(job_id).frames
        if frame not in frames:
            span = f"{frames[0]}-{frames[-1]}" if frames else "none"
            raise NotFound(f"frame {frame} is not one of job {job_id}'s frames ({span})")
    store = JobStore.for_job(job.get("storage_url") or ctx.storage_url, job_id,
                             ctx.farm.settings.storage_options)
    require_listed(store.storage, rel, f"{rel} of job {job_id} is not there: {when} "
                   f"(the job is {job['state']})")
    return file_response(request, store.storage, rel, media, download)


def _frame_route(path: str, rel: str, media: str, when: str, summary: str) -> None:
    def endpoint(request: Request, job_id: str, frame: Frame, ctx: CtxDep,
                 tenant: TenantDep) -> Response:
        return _serve(request, ctx, tenant, job_id, rel.format(n=frame_name(frame)), media, when,
                      frame=frame)

    endpoint.__name__ = "get_" + path.strip("/").replace("/", "_").replace("{frame}", "n") \
        .replace(".", "_")
    _get_and_head(path, endpoint, summary)


def _get_and_head(path: str, endpoint, summary: str) -> None:
    """GET in the schema; HEAD answers the same headers but stays out of it (one operation id)."""
    router.add_api_route(path, endpoint, methods=["GET"], response_class=Response,
                         responses=_FILE, summary=summary)
    router.add_api_route(path, endpoint, methods=["HEAD"], response_class=Response,
                         include_in_schema=False)


_frame_route("/frames/{frame}.exr", "frames/{n}.exr", "image/x-exr",
             "frames are written when all their windows are rendered",
             "A frame: EXR with RGBA (half), Z and id channels")
_frame_route("/frames/{frame}.png", "frames/{n}.png", "image/png",
             "frames are written when all their windows are rendered", "A frame's sRGB preview")
_frame_route("/work/{frame}.png", "work/{n}.png", "image/png",
             "work images are written with their frame", "A frame's depth complexity (log scale)")
_frame_route("/work/{frame}.exr", "work/{n}.exr", "image/x-exr",
             "work images are written with their frame", "A frame's raw work images")
_frame_route("/stats/{frame}.json", "stats/{n}.json", "application/json",
             "stats are written with their frame", "A frame's counters and depth complexity")
_frame_route("/windows/{frame}.json", "timing/{n}.json", "application/json",
             "window timings are written with their frame",
             "A frame's window records (rect, ms, worker, counters), once it is assembled")


def get_windows_json(request: Request, job_id: str, ctx: CtxDep, tenant: TenantDep) -> Response:
    return _serve(request, ctx, tenant, job_id, "windows.json", "application/json",
                  "windows.json is written when the job finishes")


def get_archive(request: Request, job_id: str, ctx: CtxDep, tenant: TenantDep) -> Response:
    return _serve(request, ctx, tenant, job_id, "archive.zip", "application/zip",
                  "the archive is written when the job finishes", f"hiviz-{job_id}.zip")


def get_report(request: Request, job_id: str, ctx: CtxDep, tenant: TenantDep) -> Response:
    return _serve(request, ctx, tenant, job_id, "report.html", "text/html; charset=utf-8",
                  "the report is written when the job finishes")


_get_and_head("/windows.json", get_windows_json,
              "Every window of every frame: timings and counters")
_get_and_head("/archive.zip", get_archive, "All results in one zip")
_get_and_head("/report.html", get_report, "The job's self-contained report page")
