"""`/v1/scenes`: upload a bundle (ingested as a task), read its state and summary, delete it."""

from __future__ import annotations

import asyncio
import time
from typing import Annotated

from fastapi import APIRouter, Query, Request, Response
from starlette.concurrency import run_in_threadpool

from api.app import scenes as svc
from api.app.deps import CtxDep, TenantDep
from api.app.errors import SceneRejected
from api.app.schemas import Problem, SceneList, SceneOut
from api.app.uploads import precheck, receive_upload

router = APIRouter(prefix="/v1/scenes", tags=["scenes"])
UPLOAD_ROUTE_LIMIT = 1 << 40  # the handler checks the configured limit itself, while streaming

_UPLOAD_BODY = {"requestBody": {"required": True, "content": {
    "application/octet-stream": {"schema": {"type": "string", "format": "binary"}},
    "multipart/form-data": {"schema": {"type": "object", "required": ["file"], "properties": {
        "file": {"type": "string", "format": "binary"}}}}}}}
_PROBLEMS = {413: {"model": Problem, "description": "over the upload limit"},
             415: {"model": Problem, "description": "neither octet-stream nor multipart"},
             422: {"model": Problem, "description": "the bundle was refused, with the reason"}}


@router.post("", response_model=SceneOut, status_code=202, responses={
    200: {"model": SceneOut, "description": "this bundle was uploaded before: its scene"},
    201: {"model": SceneOut, "description": "ingested while waiting (`wait`)"},
    **_PROBLEMS}, openapi_extra=_UPLOAD_BODY, max_body_size=UPLOAD_ROUTE_LIMIT,
    summary="Upload a scene bundle (.glb, .gltf, .usd*, .usdz, .zip)")
async def upload_scene(
    request: Request, response: Response, ctx: CtxDep, tenant: TenantDep,
    filename: Annotated[str | None, Query(
        max_length=255, description="the bundle's file name, for raw bodies",
        examples=["scene.glb"])] = None,
    wait: Annotated[float, Query(
        ge=0, le=120, description="seconds to wait for ingest; a refusal then answers 422")] = 0,
) -> SceneOut:
    with ctx.storage().staging_dir() as tmp:
        upload = await receive_upload(request, tmp, ctx.settings.max_upload_bytes, filename)
        upload = await run_in_threadpool(precheck, upload)
        scene, created = await run_in_threadpool(svc.add_upload, ctx, tenant, upload)
    out = await run_in_threadpool(svc.scene_out, ctx, scene)
    deadline = time.monotonic() + wait
    while out.state == "ingesting" and time.monotonic() < deadline:
        await asyncio.sleep(0.1)
        out = await run_in_threadpool(svc.scene_out, ctx, scene)
    response.headers["Location"] = f"/v1/scenes/{out.id}"
    if out.state == "failed" and wait > 0:
        raise SceneRejected(out.reason or "ingest failed", code=out.code, scene=out.id,
                            headers={"Location": f"/v1/scenes/{out.id}"})
    if not created:
        response.status_code = 200
    elif out.state == "ready":
        response.status_code = 201
    return out


@router.get("", response_model=SceneList, summary="The tenant's scenes")
def list_scenes(ctx: CtxDep, tenant: TenantDep) -> SceneList:
    return SceneList(scenes=[svc.scene_out(ctx, s) for s in ctx.records.scenes(tenant)])


@router.get("/{scene_id}", response_model=SceneOut, responses={404: {"model": Problem}},
            summary="A scene's state (ingesting, ready, failed with the reason) and summary")
def get_scene(scene_id: str, ctx: CtxDep, tenant: TenantDep) -> SceneOut:
    return svc.scene_out(ctx, svc.get_scene(ctx, tenant, scene_id))


@router.delete("/{scene_id}", status_code=204, responses={404: {"model": Problem},
                                                          409: {"model": Problem}},
               summary="Delete a scene (its pack goes when no scene uses it)")
def delete_scene(scene_id: str, ctx: CtxDep, tenant: TenantDep) -> Response:
    svc.delete_scene(ctx, tenant, scene_id)
    return Response(status_code=204)
