"""`/healthz` (the process answers), `/readyz` (Redis and storage reachable), `/metrics`."""

from __future__ import annotations

from fastapi import APIRouter
from fastapi.responses import JSONResponse, Response
from prometheus_client import CONTENT_TYPE_LATEST, generate_latest

from api.app.deps import CtxDep
from api.app.schemas import Health

router = APIRouter(tags=["health"])


@router.get("/healthz", response_model=Health, summary="Liveness: the API process answers")
def healthz() -> Health:
    return Health(status="ok")


@router.get("/readyz", response_model=Health, responses={503: {"model": Health}},
            summary="Readiness: Redis and storage are reachable")
def readyz(ctx: CtxDep):
    checks = {}
    try:
        ctx.r.ping()
        checks["redis"] = "ok"
    except Exception as exc:  # noqa: BLE001 - any failure means not ready, said in the body
        checks["redis"] = f"unreachable: {exc}"
    try:
        storage = ctx.storage()
        storage.fs.makedirs(storage.root, exist_ok=True)
        storage.fs.ls(storage.root)
        checks["storage"] = "ok"
    except Exception as exc:  # noqa: BLE001 - any failure means not ready, said in the body
        checks["storage"] = f"unreachable: {exc}"
    ok = all(v == "ok" for v in checks.values())
    body = Health(status="ok" if ok else "unavailable", checks=checks)
    return JSONResponse(body.model_dump(), status_code=200 if ok else 503)


@router.get("/metrics", response_class=Response, summary="Prometheus metrics",
            responses={200: {"content": {CONTENT_TYPE_LATEST: {}}}})
def metrics(ctx: CtxDep) -> Response:
    m = ctx.metrics
    m.tail()
    return Response(generate_latest(m.registry), media_type=CONTENT_TYPE_LATEST)
