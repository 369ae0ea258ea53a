"""The client host of the multi-host test: submits a job, reports progress, downloads results.

Run inside the client's network namespace (`python -m tests.deploy.farm_client SPEC OUT`); it
prints one JSON line per poll (state, windows stored, which worker runs which task) so the test
can strike mid-job, and a last line with `"done": true` once the results are in OUT/.
Configuration is the farm's own: HIVIZ_REDIS_URL, HIVIZ_STORAGE_URL, HIVIZ_STORAGE_OPTIONS.
"""

from __future__ import annotations

import json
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


def main(argv: list[str]) -> int:
    spec = JobSpec.model_validate_json(argv[0])
    out_dir, timeout = argv[1], float(argv[2]) if len(argv) > 2 else 300.0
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
            }
        ),
        flush=True,
    )
    return 0 if snap["state"] == "finished" else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
