"""`GET /v1/workers`: the farm's live workers (by heartbeat), their task and load."""

from __future__ import annotations

import time

from fastapi import APIRouter
from rq import Worker

from api.app.context import Context
from api.app.deps import CtxDep, TenantDep
from api.app.schemas import WorkerList, WorkerOut
from worker.state import FarmState

router = APIRouter(prefix="/v1/workers", tags=["workers"])


def worker_list(ctx: Context, tenant: str) -> WorkerList:
    live = ctx.state.live_workers()
    rq_workers = {w.name: w for w in Worker.all(connection=ctx.rq)}
    jobs = sorted({info.get("job") for info in live.values() if info.get("job")})
    p = ctx.r.pipeline(transaction=False)
    for job_id in jobs:
        p.hget(FarmState.job_key(job_id), "tenant")
    owners = dict(zip(jobs, p.execute()))
    now = time.time()
    out = []
    for name, info in sorted(live.items()):
        job_id = info.get("job") or None
        mine = job_id is not None and owners.get(job_id) == tenant
        rqw = rq_workers.get(name)
        load = done = failed = None
        if rqw is not None and rqw.birth_date is not None:
            alive_s = max(1e-3, now - rqw.birth_date.timestamp())
            busy_s = float(rqw.total_working_time or 0.0)
            if rqw.get_current_job_id() and info.get("since"):
                busy_s += max(0.0, now - float(info["since"]))
            load = round(min(1.0, busy_s / alive_s), 4)
            done, failed = int(rqw.successful_job_count), int(rqw.failed_job_count)
        at = float(info.get("at") or 0.0)
        out.append(WorkerOut(
            name=name, host=str(info.get("host", "")), pid=info.get("pid"), busy=job_id is not None,
            job=job_id if mine else None, task=info.get("task") if mine else None,
            task_since=float(info["since"]) if mine and info.get("since") else None,
            last_heartbeat=at, heartbeat_age_s=round(max(0.0, now - at), 3),
            silent=now - at > 3 * ctx.farm.settings.heartbeat_interval,
            started_at=info.get("started"), load=load, tasks_done=done, tasks_failed=failed))
    return WorkerList(workers=out)


@router.get("", response_model=WorkerList,
            summary="Live workers: current task (of your jobs), load, last heartbeat")
def list_workers(ctx: CtxDep, tenant: TenantDep) -> WorkerList:
    return worker_list(ctx, tenant)
