"""`hiviz render --farm`: submit a job, follow it with a progress bar, download its results.

The OUT/ folder ends up with the same files as a local `hiviz render` (frames, work images,
stats, windows.json, report.html, job.json, archive.zip).
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

import redis

from worker.dispatch import Farm
from worker.settings import without_password
from worker.spec import JobSpec
from worker.state import TERMINAL, wait_for_redis
from worker.storage import JobStore

SKIP_TOP = ("parts", ".staging")  # (plan.json comes too, as a local render writes it)
# How long following a job rides out its Redis being unreachable (a restart, a failover): the
# job goes on meanwhile (the workers wait for Redis too), so giving up would only strand it.
REDIS_OUTAGE_S = 120.0


class FarmJobError(RuntimeError):
    def __init__(self, job_id: str, state: str, reason: str):
        super().__init__(f"job {job_id} {state}: {reason}")
        self.job_id, self.state, self.reason = job_id, state, reason


def submit_and_follow(spec: JobSpec, redis_url: str | None, out_dir: str | os.PathLike,
                      progress: bool = True, timeout: float | None = None) -> dict:
    farm = Farm(redis_url)
    return follow_and_download(farm, farm.submit(spec), out_dir, progress, timeout)


def follow_and_download(farm: Farm, job_id: str, out_dir: str | os.PathLike, progress: bool = True,
                        timeout: float | None = None) -> dict:
    """Follow a submitted job to its end, download its results; its job.json."""
    follow(farm, job_id, progress=progress, timeout=timeout)
    download(farm, job_id, out_dir)
    return JobStore.at(out_dir).storage.read_json("job.json")


def follow(farm: Farm, job_id: str, progress: bool = True, timeout: float | None = None) -> str:
    """Wait for the job to end, showing frames assembled; raise FarmJobError unless finished."""
    total = len(farm.plan(job_id).frames)
    deadline = None if timeout is None else time.monotonic() + timeout
    bar = None
    if progress and not farm.state.live_workers():
        print(f"no worker of this farm is alive: job {job_id} waits for one (start one with "
              f"`hiviz worker --url {without_password(farm.redis_url)}`)", file=sys.stderr, flush=True)
    if progress:
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeElapsedColumn

        bar = Progress("[progress.description]{task.description}", BarColumn(), MofNCompleteColumn(),
                       TimeElapsedColumn())
        bar.start()
        task = bar.add_task(f"job {job_id[:8]} frames", total=total)
    last_event, state = "0-0", None
    try:
        while True:
            try:
                # Block on the job's event stream rather than polling Redis in a tight loop.
                events = farm.state.events(job_id, after=last_event, block_ms=1000)
                if events:
                    last_event = events[-1][0]
                state = farm.state.job_state(job_id)
                if bar:
                    bar.update(task, completed=len(farm.state.assembled(job_id)))
            except redis.exceptions.ConnectionError as exc:  # BusyLoadingError too: a restart
                print(f"lost the farm's Redis ({exc}); waiting up to {REDIS_OUTAGE_S:.0f} s for it",
                      file=sys.stderr, flush=True)
                wait_for_redis(farm.state.r, REDIS_OUTAGE_S)
                continue
            if state in TERMINAL:
                break
            if deadline is not None and time.monotonic() > deadline:
                raise TimeoutError(f"job {job_id} still {state} after {timeout} s")
    finally:
        if bar:
            bar.stop()
    if state != "finished":
        raise FarmJobError(job_id, state, farm.state.job(job_id).get("reason", ""))
    return state


def download(farm: Farm, job_id: str, out_dir: str | os.PathLike) -> list[str]:
    """Copy a job's results into a local folder."""
    job = farm.state.job(job_id) or {}
    store = farm.store(job_id, job.get("storage_url"))
    out = Path(out_dir)
    copied = []
    for rel in store.storage.list():
        if rel.split("/", 1)[0] in SKIP_TOP or "/.tmp-" in f"/{rel}":
            continue
        target = out / rel
        target.parent.mkdir(parents=True, exist_ok=True)
        tmp = target.with_name(f".{target.name}.part")
        store.storage.get_file(rel, tmp)
        os.replace(tmp, target)
        copied.append(rel)
    return copied
