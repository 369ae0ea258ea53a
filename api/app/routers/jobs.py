"""`/v1/jobs`: submit (validated fully first; Idempotency-Key honoured), list, read, control."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Body, Header, Path, Query, Response

from api.app import jobs as svc
from api.app.deps import CtxDep, TenantDep
from api.app.schemas import ControlOut, JobList, JobOut, JobState, Problem, ValidationProblem

router = APIRouter(prefix="/v1/jobs", tags=["jobs"])
JobId = Annotated[str, Path(description="a job id from `POST /v1/jobs`",
                            examples=["9b1c2d3e4f5a6b7c8d9e0f1a2b3c4d5e"])]

_EXAMPLES = {
    "orbit": {"summary": "built-in office, inline camera path", "value": {
        "scene": "office:1", "width": 256, "height": 256, "window": 64, "chunk": 4,
        "camera": {"version": 1, "fps": 24, "frames": [0, 11], "interpolation": "linear",
                   "keys": [{"time": 0.0, "position": [0, 1.7, 5], "look_at": [0, 1.5, 0]},
                            {"time": 0.5, "position": [3, 1.7, 4], "look_at": [0, 1.5, 0]}]}}},
    "scene-camera": {"summary": "uploaded scene, its own camera", "value": {
        "scene": "3f2a9c0e5b7d41c8a6e0f1d2c3b4a596", "frames": [0, 23],
        "camera": {"version": 1, "scene_camera": "Camera"}, "algorithm": "hzb", "samples": 4}},
}


@router.post("", response_model=JobOut, status_code=201, responses={
    200: {"model": JobOut, "description": "a repeat of an earlier request with this Idempotency-Key"},
    409: {"model": Problem, "description": "Idempotency-Key reused with another spec"},
    422: {"model": ValidationProblem, "description": "every invalid field, with its path"},
    429: {"model": Problem, "description": "too many jobs in flight (see Retry-After)"}},
    summary="Submit an animation job")
def submit_job(
    response: Response, ctx: CtxDep, tenant: TenantDep,
    spec: Annotated[svc.JobRequest, Body(openapi_examples=_EXAMPLES)],
    idempotency_key: Annotated[str | None, Header(
        min_length=1, max_length=255,
        description="repeat a request with the same key and spec to get the same job")] = None,
) -> JobOut:
    job, created = svc.submit(ctx, tenant, spec, idempotency_key)
    response.status_code = 201 if created else 200
    response.headers["Location"] = f"/v1/jobs/{job.id}"
    return job


@router.get("", response_model=JobList, summary="The tenant's jobs, newest first")
def list_jobs(
    ctx: CtxDep, tenant: TenantDep,
    state: Annotated[JobState | None, Query(description="only jobs in this state")] = None,
    limit: Annotated[int, Query(ge=1, le=1000)] = 100,
    offset: Annotated[int, Query(ge=0)] = 0,
) -> JobList:
    return svc.list_jobs(ctx, tenant, state, limit, offset)


@router.get("/{job_id}", response_model=JobOut, responses={
    304: {"description": "unchanged since the ETag given in If-None-Match"},
    404: {"model": Problem}},
            summary="State, progress per frame, windows done of total, ETA")
async def get_job(job_id: JobId, ctx: CtxDep, tenant: TenantDep,
            if_none_match: Annotated[str | None, Header(max_length=200)] = None) -> Response:
    # The hottest call of the API (every follower polls it): serialized here, once per change
    # of the job, instead of FastAPI dumping and re-validating the model on every call.
    data, version = await svc.owned_job_json(ctx, tenant, job_id)
    etag = f'"{version}"'
    headers = {"ETag": etag, "Cache-Control": "private, no-cache"}
    if if_none_match and etag in [m.strip() for m in if_none_match.split(",")]:
        return Response(status_code=304, headers=headers)
    return Response(data, media_type="application/json", headers=headers)


def _control(verb: str, doc: str):
    def endpoint(job_id: JobId, ctx: CtxDep, tenant: TenantDep) -> ControlOut:
        return svc.control(ctx, tenant, job_id, verb)

    endpoint.__name__ = f"{verb}_job"
    router.add_api_route(f"/{{job_id}}/{verb}", endpoint, methods=["POST"],
                         response_model=ControlOut, summary=doc,
                         responses={404: {"model": Problem}, 409: {"model": Problem},
                                    **({429: {"model": Problem}} if verb == "retry" else {})})


_control("cancel", "Cancel: queued tasks are dropped, running ones stop at their next frame")
_control("pause", "Pause: running tasks stop at their next frame; nothing new starts")
_control("resume", "Resume a paused job")
_control("retry", "Retry a failed job's failed windows (windows already stored are kept)")


@router.delete("/{job_id}", status_code=204, responses={404: {"model": Problem}},
               summary="Delete a job and all its results")
def delete_job(job_id: JobId, ctx: CtxDep, tenant: TenantDep) -> Response:
    svc.delete_job(ctx, tenant, job_id)
    return Response(status_code=204)
