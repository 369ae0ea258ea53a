"""The client host of the multi-host test: submits a job, reports progress, downloads results.

Run inside the client's network namespace (`python -m tests.deploy.farm_client SPEC OUT`); it
prints one JSON line per poll (state, windows stored, which worker runs which task) so the test
can strike mid-job, and a last line with `"done": true` once the results are in OUT/.
With HIVIZ_API_URL and HIVIZ_TOKEN set it goes through the REST API; otherwise straight to the
farm (HIVIZ_REDIS_URL, HIVIZ_STORAGE_URL, HIVIZ_STORAGE_OPTIONS), as the benchmark does.
"""

from __future__ import annotations

import json
import os
import sys
import time

from worker.client import download
from worker.dispatch import Farm
from worker.spec import JobSpec
from worker.state import TERMINAL


def snapshot(farm: Farm, job_id: str, t0: float) -> dict:
    state = farm.state
    tasks = state.tasks(job_id)
    progress = state.progress(job_id)
    return {
        "t": round(time.monotonic() - t0, 3),
        "state": state.job_state(job_id),
        "windows_done": progress["windows_done"],
        "windows_total": progress["windows_total"],
        "frames_assembled": len(progress["frames_assembled"]),
        "running": {
            tid: t.get("worker", "") for tid, t in tasks.items() if t.get("state") == "running"
        },
        "task_states": {
            s: sum(1 for t in tasks.values() if t.get("state") == s)
            for s in {t.get("state") for t in tasks.values()}
        },
        "workers": sorted(state.live_workers()),
    }


def task_times(farm: Farm, job_id: str) -> list[dict]:
    """When each task's last RQ job was queued, started and ended, and by which worker."""
    from rq.exceptions import NoSuchJobError
    from rq.job import Job

    out = []
    for tid, task in farm.state.tasks(job_id).items():
        try:
            job = Job.fetch(task.get("token", ""), connection=farm.rq)
        except NoSuchJobError:  # expired or never queued: no times to report
            continue
        if job.enqueued_at and job.started_at and job.ended_at:
            out.append(
                {
                    "task": tid,
                    "worker": job.worker_name or task.get("worker", ""),
                    "enqueued_at": job.enqueued_at.timestamp(),
                    "started_at": job.started_at.timestamp(),
                    "ended_at": job.ended_at.timestamp(),
                }
            )
    return out


def main_api(spec: JobSpec, out_dir: str, timeout: float) -> int:
    """The same through the REST API (HIVIZ_API_URL, HIVIZ_TOKEN): submit, poll, download."""
    from api.client import HivizClient

    with HivizClient() as client:
        t0 = time.monotonic()
        job_id = client.submit(spec.to_json())["id"]
        print(json.dumps({"job": job_id}), flush=True)
        while True:
            job = client.job(job_id)
            snap = {
                "t": round(time.monotonic() - t0, 3),
                "state": job["state"],
                "windows_done": job["progress"]["windows_done"],
                "windows_total": job["progress"]["windows_total"],
                "frames_assembled": job["progress"]["frames_assembled"],
                "running": {
                    w["task"]: w["name"]
                    for w in client.workers()
                    if w.get("busy") and w.get("job") == job_id and w.get("task")
                },
            }
            print(json.dumps(snap), flush=True)
            if snap["state"] in TERMINAL:
                break
            if snap["t"] > timeout:
                print(json.dumps({"error": f"job still {snap['state']} after {timeout} s"}))
                return 1
            time.sleep(0.5)
        elapsed = time.monotonic() - t0
        if snap["state"] == "finished":
            client.download(job_id, out_dir)
        print(
            json.dumps(
                {
                    "done": True,
                    "state": snap["state"],
                    "elapsed": elapsed,
                    "reason": job.get("reason", ""),
                    "via": "api",
                }
            ),
            flush=True,
        )
    return 0 if snap["state"] == "finished" else 1


def main(argv: list[str]) -> int:
    spec = JobSpec.model_validate_json(argv[0])
    out_dir, timeout = argv[1], float(argv[2]) if len(argv) > 2 else 300.0
    if os.environ.get("HIVIZ_API_URL"):
        return main_api(spec, out_dir, timeout)
    farm = Farm()
    t0 = time.monotonic()
    job_id = farm.submit(spec, workers=int(argv[3]) if len(argv) > 3 else None)
    print(json.dumps({"job": job_id}), flush=True)
    while True:
        snap = snapshot(farm, job_id, t0)
        print(json.dumps(snap), flush=True)
        if snap["state"] in TERMINAL:
            break
        if snap["t"] > timeout:
            print(json.dumps({"error": f"job still {snap['state']} after {timeout} s"}), flush=True)
            return 1
        time.sleep(0.5)
    elapsed = time.monotonic() - t0
    if snap["state"] == "finished":
        download(farm, job_id, out_dir)
    print(
        json.dumps(
            {
                "done": True,
                "state": snap["state"],
                "elapsed": elapsed,
                "reason": (farm.state.job(job_id) or {}).get("reason", ""),
                "tasks": task_times(farm, job_id),
            }
        ),
        flush=True,
    )
    return 0 if snap["state"] == "finished" else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
