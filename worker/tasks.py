"""The RQ task: `run_task(job_id, task_id, token)`, thin, taking ids only.

It claims the task in the farm state (the token fences off stale copies), does the work of its
kind (render a window over a chunk of frames, assemble a frame, finish the job) and records the
outcome. A failure is recorded with its reason; the farm state decides whether RQ retries it.
The render task that stores a frame's last window also stitches that frame, under the assembly
task's own token, so a frame costs no RQ job of its own; a re-queued assembly runs as an RQ task.
Callable directly in tests: it needs only Redis and storage.
"""

from __future__ import annotations

import json
import logging
import os
import socket
import threading
import time

from worker.assemble import finish_job, write_frame
from worker.dispatch import Farm
from worker.planner import Plan
from worker.scenes import SCENES
from worker.spec import JobSpec
from worker.state import FINISH_TASK, Failure, assemble_task_id, new_token, wall_clock_failure
from worker.storage import Storage
from worker.windows import WindowPart, render_window_frames

log = logging.getLogger("hiviz.tasks")

# Set in a work horse when its worker is asked to stop (SIGTERM): the task hands back the rest
# of its frames at the next frame boundary instead of finishing them.
STOP_REQUESTED = threading.Event()


class ResourceLimitExceeded(Exception):
    """A per-task cap (memory) was exceeded: the task fails for good with the reason."""


def worker_name() -> str:
    return os.environ.get("RQ_WORKER_ID") or f"{socket.gethostname()}.{os.getpid()}"


def run_task(job_id: str, task_id: str, token: str) -> str:
    farm = Farm()
    state = farm.state
    worker = worker_name()
    core = _core_mismatch(farm, job_id, task_id, worker)
    banned_ok = _may_work_on(farm, job_id, worker) and core != "another worker has it"
    verdict = state.claim(job_id, task_id, token, worker, banned_ok=banned_ok)
    if verdict == "banned":
        return _hand_to_another_worker(farm, job_id, task_id, token)
    if verdict != "ok":
        log.info("task %s/%s not run: %s", job_id, task_id, verdict)
        return verdict
    if core:  # no live worker runs the job's build: its frames cannot be made of one build
        state.record_failure(job_id, task_id, token, worker, core, permanent=True,
                             max_attempts=farm.settings.max_attempts)
        farm.job_failed(job_id)
        return f"failed: {core}"
    try:
        limit_memory(farm.settings.task_memory_mb)
        kind, context = _context(farm, job_id, task_id)
        if kind == "render":
            return _render(farm, context, job_id, task_id, token, worker)
        if kind == "assemble":
            return _assemble(farm, context, job_id, task_id, token)
        return _finish(farm, context, job_id, token)
    except Exception as exc:
        failure = describe_failure(exc, farm)
        outcome = state.record_failure(job_id, task_id, token, worker, failure.reason,
                                       **failure.counting(farm.settings))
        log.warning("task %s/%s failed (%s): %s", job_id, task_id, outcome, failure.reason)
        if outcome == "retry":
            raise  # RQ retries it, with backoff
        if outcome == "failed":
            farm.job_failed(job_id)
        return f"failed: {failure.reason}"


def limit_memory(cap_mb: int) -> None:
    """Cap this work horse's private memory at what it inherited plus `cap_mb`."""
    from renderer.memory_cap import cap_private_memory

    cap_private_memory(cap_mb * 2**20)


def describe_failure(exc: BaseException, farm: Farm) -> Failure:
    from rq.timeouts import JobTimeoutException

    if isinstance(exc, JobTimeoutException):  # this worker's limit (FarmWorker.execute_job)
        return wall_clock_failure(farm.settings)
    if isinstance(exc, MemoryError):
        return Failure(f"memory limit of {farm.settings.task_memory_mb} MiB exceeded", permanent=True)
    if isinstance(exc, ResourceLimitExceeded):
        return Failure(str(exc), permanent=True)
    return Failure(f"{type(exc).__name__}: {exc}")


def _may_work_on(farm: Farm, job_id: str, worker: str) -> bool:
    """False when this worker failed this job too often and a better worker is alive that
    takes the job's tasks (serves its queue: a worker of the high queue only never would, and
    the task went round this one for ever)."""
    limit = farm.settings.worker_failure_limit
    fails = farm.state.worker_failures(job_id)
    if fails.get(worker, 0) < limit:
        return True
    others = [w for w in _takers(farm, job_id, worker) if fails.get(w, 0) < limit]
    return not others


def _takers(farm: Farm, job_id: str, worker: str) -> dict[str, dict]:
    """The live workers other than `worker` that take tasks from the job's queue (a heartbeat
    without its queues, from an older worker, served them all)."""
    queue = farm.state.r.hget(farm.state.job_key(job_id), "queue")
    return {name: info for name, info in farm.state.live_workers().items()
            if name != worker and (not queue or queue in info.get("queues", [queue]))}


def _core_mismatch(farm: Farm, job_id: str, task_id: str, worker: str) -> str:
    """For a render task: "" when this worker runs the core build the job's windows come from
    (the first render task pins it); "another worker has it" when a live worker does; else
    why the job cannot go on. Builds differ in their last bits, and a frame stitched from two
    would show it; a rolling upgrade leaves the old build's jobs to the old workers."""
    if not task_id.startswith("r"):
        return ""  # assembly and the finish read stored windows; they render nothing
    from renderer.render import core_build

    mine = core_build()
    pinned = farm.state.pin_core(job_id, mine)
    if pinned == mine:
        return ""
    if any(info.get("core") == pinned for info in _takers(farm, job_id, worker).values()):
        return "another worker has it"
    return (f"the job's windows so far were rendered by core build {pinned}, which no live worker "
            f"runs (this worker runs {mine}); a frame is stitched from one build only: resubmit the job")


def _hand_to_another_worker(farm: Farm, job_id: str, task_id: str, token: str) -> str:
    time.sleep(1.0)  # let a healthier worker be the one to dequeue it
    fresh = new_token(job_id, task_id)
    if farm.state.release(job_id, task_id, token, "queued", new_token=fresh):
        farm.push(job_id, task_id, fresh)
    return "banned"


def _context(farm: Farm, job_id: str, task_id: str):
    """The task's kind and its job's record, spec, plan and store, in one round trip (the job's
    hash holds the spec and the plan)."""
    state = farm.state
    p = state.r.pipeline(transaction=False)
    p.hget(state.task_key(job_id, task_id), "kind")
    p.hgetall(state.job_key(job_id))
    kind, job = p.execute()
    if not job:
        raise LookupError(f"job {job_id} is not in the farm state")
    spec = JobSpec.load(job["spec"])
    plan = Plan.from_json(json.loads(job["plan"]))
    return kind, (job, spec, plan, farm.store(job_id, job["storage_url"]))


def _render(farm: Farm, context, job_id: str, task_id: str, token: str, worker: str) -> str:
    state = farm.state
    job, spec, plan, store = context
    task = plan.task(task_id)
    window = plan.windows[task.window]
    # Frames this window already has (a retry resumes where the last attempt stopped).
    p = state.r.pipeline(transaction=False)
    for f in task.frames:
        p.sismember(state._k(job_id, f"frame:{f}"), window.key)
    stored = {f for f, has in zip(task.frames, p.execute()) if has}
    loaded = SCENES.get(spec.scene, Storage(job["storage_url"], farm.settings.storage_options),
                        farm.settings.cache_dir)
    stop = {"why": "", "job": job.get("state")}

    def should_stop(frame: int) -> bool:
        # The job's state as of the last window stored, and whether the task is still this
        # horse's: one that was stopped (SIGSTOP, a stalled VM) while the reaper gave its task
        # to another worker went on rendering and left parts in the finished job's folder.
        if STOP_REQUESTED.is_set():
            stop["why"] = "shutdown"
        elif stop["job"] in ("cancelled", "failed", "paused"):
            stop["why"] = stop["job"]
        elif stop["job"] == "finished":
            stop["why"] = "stale"
        return bool(stop["why"])

    for part in render_window_frames(loaded, spec, plan, window, task.frames, worker=worker,
                                     skip=stored.__contains__, should_stop=should_stop):
        if state.task_token(job_id, task_id) != token:  # taken over while this frame rendered
            stop["why"] = "stale"
            break
        store.write_part(part.frame, window.key, part.arrays(), part.meta())
        due, stop["job"] = state.window_stored(job_id, part.frame, window.key, part.meta())
        if due:
            _assemble_here(farm, context, job_id, part.frame, worker)
    why = stop["why"]
    if "cancelled" in (why, stop["job"]):
        # This horse's last window may have been stored after the cancel deleted the unstitched
        # windows (also when it was the task's last frame, and the loop simply ended).
        farm.drop_parts(job_id)
    if why == "shutdown":
        fresh = new_token(job_id, task_id)
        if state.release(job_id, task_id, token, "queued", new_token=fresh):
            farm.push(job_id, task_id, fresh, at_front=True)
        return "handed back"
    if why == "paused":
        state.release(job_id, task_id, token, "pending")
        return "paused"
    if why == "stale":
        return "stale"  # the task is another worker's now
    if why:
        state.release(job_id, task_id, token, "cancelled")
        return why
    state.complete(job_id, task_id, token)
    return "done"


def _assemble_here(farm: Farm, context, job_id: str, frame: int, worker: str) -> None:
    """The task whose window completed a frame stitches it at once, in its own work horse: no
    RQ job and no fork per frame (about 40 ms each, a tenth of a 512 x 512 frame's farm time).
    The assembly keeps its own task in the farm state, queued, claimed and completed under a
    token, so a horse that dies mid-way leaves it running on a lost worker, and the reaper and
    reconciler re-queue it like any other task; a failure here is counted and re-queued."""
    state = farm.state
    task_id = assemble_task_id(frame)
    token = new_token(job_id, task_id)
    if not state.mark_queued(job_id, task_id, token):
        return
    if state.claim(job_id, task_id, token, worker) != "ok":
        return  # the job was paused or cancelled meanwhile: the claim filed the task accordingly
    try:
        _assemble(farm, context, job_id, task_id, token)
    except Exception as exc:  # noqa: BLE001 (counted with its reason and re-queued, or the job fails)
        failure = describe_failure(exc, farm)
        fresh = new_token(job_id, task_id)
        outcome = state.record_failure(job_id, task_id, token, worker, failure.reason, requeue_token=fresh,
                                       **failure.counting(farm.settings))
        log.warning("assembly %s/%s failed (%s): %s", job_id, task_id, outcome, failure.reason)
        if outcome == "requeued":
            farm.push(job_id, task_id, fresh, at_front=True)
        elif outcome == "failed":
            farm.job_failed(job_id)


def _assemble(farm: Farm, context, job_id: str, task_id: str, token: str) -> str:
    """Stitch a frame. The frame is noted assembled before the task is done: a horse that dies
    between the two leaves the task running on a lost worker, and its retry (re-queued by the
    reaper) finds the frame assembled and only completes. The other order left a done task and
    a frame never noted, and the job waited for it for ever."""
    state = farm.state
    job, spec, plan, store = context
    frame = int(task_id[1:])
    def already_done() -> str:
        state.frame_assembled(job_id, frame)  # (noted already, unless Redis lost the note)
        state.complete(job_id, task_id, token)
        farm.promote_ready(job_id)  # the finish task, if that attempt died before queueing it
        farm.finish_due(job_id)
        return "assembled"

    if frame in state.assembled(job_id):  # a retry of an attempt that died after noting it
        return already_done()
    clock = time.perf_counter()
    try:
        parts = [WindowPart.from_stored(*store.read_part(frame, w.key)) for w in plan.windows]
    except FileNotFoundError:
        # Redis lost the note (its last second of writes, after a crash) while the frame's
        # files, its timing file last, are stored and its parts dropped.
        if store.frame_assembled(frame):
            return already_done()
        raise
    read_ms = (time.perf_counter() - clock) * 1000
    timings = write_frame(store, spec, plan, frame, parts, float(job["created_at"]))
    state.r.hset(state._k(job_id, "assembly"), str(frame), json.dumps({**timings, "read_ms": read_ms}))
    last = state.frame_assembled(job_id, frame)
    state.complete(job_id, task_id, token)
    store.drop_parts(frame)
    if last:
        farm.finish_due(job_id)
    return "assembled"


def _finish(farm: Farm, context, job_id: str, token: str) -> str:
    state = farm.state
    job, spec, plan, store = context
    record = {"id": job_id, "tenant": job.get("tenant", ""), "queue": job.get("queue", ""),
              "created_at": float(job["created_at"]),
              "started_at": float(job["started_at"] or job["created_at"]),
              "finished_at": time.time()}
    assembly = [json.loads(v) for v in state.r.hvals(state._k(job_id, "assembly"))]
    finish_job(store, spec, plan, record, float(job["created_at"]), assembly=assembly)
    store.storage.delete("parts")
    # Finished before the task is done (as _assemble): a horse dying between the two leaves a
    # finished job, not a done finish task under a job that runs for ever.
    state.set_job_state(job_id, "finished")
    state.complete(job_id, FINISH_TASK, token)
    farm.mark_inactive(job_id)
    return "finished"

