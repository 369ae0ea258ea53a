"""The farm's own record of every job and task, in Redis: the source of truth, not RQ's job status.

Every change is a compare-and-set (WATCH / MULTI on the task's key), fenced by a *token*: each time
a task is put on a queue it gets a fresh token, which is also the RQ job id. Only the RQ job
holding the task's current token may claim it, so stale copies (a job RQ re-runs after it was
reaped, a duplicate left in a queue after pause and resume) do nothing.

Keys, under `hiviz:`:
  job:<id>                 hash: spec, plan, state, reason, times, counts
  job:<id>:task:<tid>      hash: kind, state, token, worker, attempts, reason, times
  job:<id>:failures:<tid>  list of JSON failures {worker, reason, at, lost, once}
  job:<id>:running         set of task ids running now (what the reaper scans)
  job:<id>:frame:<f>       set of window keys stored for frame f
  job:<id>:assembled       set of frames assembled
  job:<id>:worker-fails    hash worker -> failures on this job
  job:<id>:events          stream of events for followers (window, frame, job, task)
  jobs                     sorted set of job ids by creation time
  active                   set of jobs not finished, failed or cancelled
  worker:<name>            heartbeat, expires unless refreshed: {host, pid, job, task, since,
                           started, core, task_memory_mb, queues, at}
  workers                  sorted set of worker names by last heartbeat
"""

from __future__ import annotations

import json
import time
import uuid
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

import redis

from worker.planner import Plan

PREFIX = "hiviz"
TERMINAL = frozenset({"finished", "failed", "cancelled"})
# Only a counter the job was created with is counted on: a job from before the counter (the
# list then counts its frames assembled) or deleted meanwhile (no hash to recreate) has none.
_WINDOWS_STORED = """
local added = redis.call('SADD', KEYS[1], unpack(ARGV))
if added > 0 and redis.call('HEXISTS', KEYS[2], 'windows_stored') == 1 then
  redis.call('HINCRBY', KEYS[2], 'windows_stored', added)
end
return redis.call('SCARD', KEYS[1])
"""
EVENTS_MAXLEN = 20_000

# Task states: waiting (assembly whose inputs are not all there), pending (ready, not queued:
# paused or retried), queued, running, done, failed, cancelled.


def wait_for_redis(conn: redis.Redis, timeout: float | None = None) -> None:
    """Until Redis answers (refused, or still loading its append-only file: a restart), at most
    `timeout` seconds; a refused password raises at once."""
    deadline = None if timeout is None else time.monotonic() + timeout
    while True:
        try:
            conn.ping()
            return
        except redis.exceptions.ConnectionError as exc:  # BusyLoadingError too
            if deadline is not None and time.monotonic() > deadline or isinstance(
                    exc, redis.exceptions.AuthenticationError):
                raise
            time.sleep(0.5)


def new_token(job_id: str, task_id: str) -> str:
    return f"hiviz_{job_id}_{task_id}_{uuid.uuid4().hex[:8]}"  # RQ ids: letters, digits, _ and -


def assemble_task_id(frame: int) -> str:
    return f"a{frame:06d}"


FINISH_TASK = "finish"


@dataclass(frozen=True)
class Failure:
    """Why an attempt failed, and how the farm state should count it (FarmState.record_failure)."""

    reason: str
    permanent: bool = False  # fails the task at once: a memory cap would be hit again
    # One more try, by another worker while one takes the job's tasks: a task over its wall-clock
    # limit may be too long for any worker, or stuck on a sick host (a hung mount, a starved
    # core); a second time, anywhere, fails it.
    once: bool = False

    def counting(self, settings) -> dict:
        """record_failure's keywords for this failure."""
        return {"permanent": self.permanent, "once": self.once, "max_attempts": settings.max_attempts,
                "worker_fails": settings.worker_failure_limit if self.once else 1}


def wall_clock_failure(settings) -> Failure:
    return Failure(f"wall-clock limit of {settings.task_timeout} s exceeded", once=True)


class FarmState:
    def __init__(self, client: redis.Redis):
        # Our own connection with str responses; RQ keeps its bytes connection.
        source = client.connection_pool
        kwargs = {**source.connection_kwargs, "decode_responses": True}
        self.r = redis.Redis(connection_pool=redis.ConnectionPool(
            connection_class=source.connection_class, **kwargs))

    @staticmethod
    def from_url(url: str) -> FarmState:
        return FarmState(redis.Redis.from_url(url))

    # -- keys ------------------------------------------------------------------------------
    @staticmethod
    def job_key(job_id: str) -> str:
        return f"{PREFIX}:job:{job_id}"

    def task_key(self, job_id: str, task_id: str) -> str:
        return f"{self.job_key(job_id)}:task:{task_id}"

    def _k(self, job_id: str, suffix: str) -> str:
        return f"{self.job_key(job_id)}:{suffix}"

    # -- jobs ------------------------------------------------------------------------------
    def create_job(self, job_id: str, spec: dict, plan: Plan, storage_url: str, queue: str,
                   tenant: str = "", tasks_done: Iterable[str] = (),
                   frames_stored: dict[int, set[str]] | None = None,
                   frames_assembled: Iterable[int] = (), state: str = "queued") -> None:
        """Record a new job and all its tasks (`tasks_done` etc. when rebuilding from storage)."""
        done = set(tasks_done)
        stored = frames_stored or {}
        assembled = set(frames_assembled)
        now = time.time()
        p = self.r.pipeline(transaction=True)
        p.hset(self.job_key(job_id), mapping={
            "id": job_id, "spec": json.dumps(spec), "plan": json.dumps(plan.to_json()),
            "state": state, "reason": "", "storage_url": storage_url, "queue": queue,
            "tenant": tenant, "created_at": now, "started_at": "", "finished_at": "",
            "frames": len(plan.frames), "windows_per_frame": len(plan.windows),
            "tasks": len(plan.tasks),
            # Distinct windows stored, as the frames' sets hold them (a rebuilt job has some).
            "windows_stored": sum(len(stored.get(f, ())) for f in plan.frames)})
        for t in plan.tasks:
            p.hset(self.task_key(job_id, t.id), mapping=_task_fields(
                "render", "done" if t.id in done else "pending"))
        for f in plan.frames:
            if f in assembled:
                state_f = "done"
            else:
                state_f = "pending" if len(stored.get(f, ())) == len(plan.windows) else "waiting"
            p.hset(self.task_key(job_id, assemble_task_id(f)), mapping=_task_fields("assemble", state_f))
            if stored.get(f):
                p.sadd(self._k(job_id, f"frame:{f}"), *stored[f])
        if assembled:
            p.sadd(self._k(job_id, "assembled"), *assembled)
        p.hset(self.task_key(job_id, FINISH_TASK), mapping=_task_fields(
            "finish", "pending" if len(assembled) == len(plan.frames) else "waiting"))
        p.zadd(f"{PREFIX}:jobs", {job_id: now})
        p.sadd(f"{PREFIX}:active", job_id)
        p.execute()
        self.event(job_id, "job", state=state)

    def job(self, job_id: str) -> dict[str, Any] | None:
        data = self.r.hgetall(self.job_key(job_id))
        return data or None

    def job_exists(self, job_id: str) -> bool:
        return bool(self.r.exists(self.job_key(job_id)))

    def job_state(self, job_id: str) -> str | None:
        return self.r.hget(self.job_key(job_id), "state")

    def plan(self, job_id: str) -> Plan:
        return Plan.from_json(json.loads(self.r.hget(self.job_key(job_id), "plan")))

    def spec(self, job_id: str) -> dict:
        return json.loads(self.r.hget(self.job_key(job_id), "spec"))

    def active_jobs(self) -> list[str]:
        return sorted(self.r.smembers(f"{PREFIX}:active"))

    def list_jobs(self) -> list[str]:
        return list(self.r.zrange(f"{PREFIX}:jobs", 0, -1))

    def set_job_state(self, job_id: str, new: str, *, expect: Iterable[str] | None = None,
                      reason: str | None = None) -> bool:
        """CAS the job's state; terminal states are final unless `expect` names them."""
        key = self.job_key(job_id)
        allowed = set(expect) if expect is not None else None

        def tx(pipe: redis.client.Pipeline) -> bool:
            cur = pipe.hget(key, "state")
            if cur is None:
                pipe.multi()
                return False
            if (allowed is not None and cur not in allowed) or (allowed is None and cur in TERMINAL):
                pipe.multi()
                return False
            fields: dict[str, Any] = {"state": new}
            if reason is not None:
                fields["reason"] = reason
            if new == "running" and not pipe.hget(key, "started_at"):
                fields["started_at"] = time.time()
            pipe.multi()
            if new in TERMINAL:
                self._end_job(pipe, job_id, fields)
            else:
                pipe.hset(key, mapping=fields)
                pipe.sadd(f"{PREFIX}:active", job_id)
            return True

        changed = self.r.transaction(tx, key, value_from_callable=True)
        if changed:
            self.event(job_id, "job", state=new, reason=reason or "")
        return changed

    def _end_job(self, pipe: redis.client.Pipeline, job_id: str, fields: dict[str, Any]) -> None:
        """In a transaction: the job takes `fields` (a terminal state) and leaves the active set."""
        pipe.hset(self.job_key(job_id), mapping={**fields, "finished_at": time.time()})
        pipe.srem(f"{PREFIX}:active", job_id)

    def delete_job(self, job_id: str) -> None:
        keys = list(self.r.scan_iter(f"{self.job_key(job_id)}:*", count=1000))
        p = self.r.pipeline()
        for i in range(0, len(keys), 500):
            p.delete(*keys[i:i + 500])
        p.delete(self.job_key(job_id))
        p.zrem(f"{PREFIX}:jobs", job_id)
        p.srem(f"{PREFIX}:active", job_id)
        p.execute()

    # -- tasks -----------------------------------------------------------------------------
    def task(self, job_id: str, task_id: str) -> dict[str, str]:
        return self.r.hgetall(self.task_key(job_id, task_id))

    def tasks(self, job_id: str) -> dict[str, dict[str, str]]:
        plan = self.plan(job_id)
        ids = [t.id for t in plan.tasks] + [assemble_task_id(f) for f in plan.frames] + [FINISH_TASK]
        p = self.r.pipeline(transaction=False)
        for tid in ids:
            p.hgetall(self.task_key(job_id, tid))
        return dict(zip(ids, p.execute()))

    def failures(self, job_id: str, task_id: str) -> list[dict]:
        return [json.loads(x) for x in self.r.lrange(self._k(job_id, f"failures:{task_id}"), 0, -1)]

    def running(self, job_id: str) -> set[str]:
        return self.r.smembers(self._k(job_id, "running"))

    def _task_cas(self, job_id: str, task_id: str, decide) -> Any:
        """Run `decide(task, job_state, pipe) -> (result, fields | None, extra)` atomically."""
        tkey, jkey = self.task_key(job_id, task_id), self.job_key(job_id)

        def tx(pipe: redis.client.Pipeline):
            task = pipe.hgetall(tkey)
            job_state = pipe.hget(jkey, "state")
            result, fields, extra = decide(task, job_state)
            pipe.multi()
            if task and fields:
                pipe.hset(tkey, mapping=fields)
            if extra:
                extra(pipe)
            return result

        return self.r.transaction(tx, tkey, jkey, value_from_callable=True)

    def reset_for_retry(self, job_id: str, task_id: str, to_state: str) -> bool:
        """A failed job's undone task, back to `to_state` ('pending' or 'waiting') with no token
        and no failures: failed, cancelled, and also queued ones (an RQ retry scheduled before
        the job failed), whose old token a late claim then finds stale."""
        fails_key = self._k(job_id, f"failures:{task_id}")

        def decide(task, job_state):
            if not task or task["state"] not in ("failed", "cancelled", "queued", "pending"):
                return False, None, None
            return True, {"state": to_state, "token": "", "attempts": 0, "reason": ""}, \
                lambda p: p.delete(fails_key)

        return self._task_cas(job_id, task_id, decide)

    def mark_queued(self, job_id: str, task_id: str, token: str,
                    expect: Iterable[str] = ("pending",)) -> bool:
        """Give the task a fresh token before its RQ job is enqueued under that id."""
        allowed = set(expect)
        running_key = self._k(job_id, "running")

        def decide(task, job_state):
            if not task or task["state"] not in allowed or job_state in TERMINAL:
                return False, None, None
            return True, {"state": "queued", "token": token, "queued_at": time.time()}, \
                lambda p: p.srem(running_key, task_id)

        return self._task_cas(job_id, task_id, decide)

    def pin_core(self, job_id: str, core: str) -> str:
        """The core build the job's windows come from: the first to ask sets it."""
        key = self.job_key(job_id)
        p = self.r.pipeline(transaction=False)
        p.hsetnx(key, "core", core)
        p.hget(key, "core")
        return p.execute()[1]

    def task_token(self, job_id: str, task_id: str) -> str | None:
        """The token the task runs under now (another worker's, once the reaper re-queued it)."""
        return self.r.hget(self.task_key(job_id, task_id), "token")

    def claim(self, job_id: str, task_id: str, token: str, worker: str,
              banned_ok: bool = True) -> str:
        """A worker takes the task: 'ok', or why not ('stale', 'cancelled', 'paused', 'banned').

        `banned_ok` is False when this worker failed this job too often and another live worker
        could take the task instead.
        """
        running_key = self._k(job_id, "running")

        def decide(task, job_state):
            if not task or task.get("token") != token or task["state"] != "queued":
                return "stale", None, None
            if job_state in TERMINAL:
                return "cancelled", {"state": "cancelled"}, None
            if job_state == "paused":
                return "paused", {"state": "pending", "token": ""}, None
            if not banned_ok:
                return "banned", None, None
            fields = {"state": "running", "worker": worker, "started_at": time.time(),
                      "attempts": int(task.get("attempts") or 0) + 1}
            seen["job"] = job_state
            return "ok", fields, lambda p: p.sadd(running_key, task_id)

        seen: dict[str, str | None] = {}
        verdict = self._task_cas(job_id, task_id, decide)
        if verdict == "ok" and seen.get("job") == "queued":
            self.set_job_state(job_id, "running", expect=("queued",))
        return verdict

    def complete(self, job_id: str, task_id: str, token: str) -> bool:
        running_key = self._k(job_id, "running")

        def decide(task, job_state):
            if not task or task.get("token") != token or task["state"] != "running":
                return False, None, None
            return True, {"state": "done", "ended_at": time.time()}, \
                lambda p: p.srem(running_key, task_id)

        return self._task_cas(job_id, task_id, decide)

    def release(self, job_id: str, task_id: str, token: str, to_state: str,
                new_token: str = "") -> bool:
        """Hand a running task back: to 'queued' under `new_token`, to 'pending' or 'cancelled'."""
        running_key = self._k(job_id, "running")

        def decide(task, job_state):
            if not task or task.get("token") != token or task["state"] not in ("running", "queued"):
                return False, None, None
            fields = {"state": to_state, "token": new_token, "worker": ""}
            return True, fields, lambda p: p.srem(running_key, task_id)

        return self._task_cas(job_id, task_id, decide)

    def record_failure(self, job_id: str, task_id: str, token: str, worker: str, reason: str, *,
                       max_attempts: int, permanent: bool = False, once: bool = False,
                       lost: bool = False, requeue_token: str = "", worker_fails: int = 1) -> str:
        """Count a failed attempt and decide: 'retry' (same token, RQ retries it), 'requeued'
        (under `requeue_token`), 'failed' (the job fails with the reason) or 'stale'.

        A task fails for good when the reason is permanent, attempts are used up, the same
        reason was seen on two different workers (the scene, not the host, is broken), or, for a
        failure that gets one more try (`once`), a second such failure on any worker. A lost worker says
        nothing about the task, so it only counts towards a looser bound. The failure counts
        `worker_fails` against the worker on this job (worker_failure_limit keeps it off).
        """
        fails_key = self._k(job_id, f"failures:{task_id}")
        running_key = self._k(job_id, "running")
        wf_key = self._k(job_id, "worker-fails")
        entry = json.dumps({"worker": worker, "reason": reason, "at": time.time(), "lost": lost, "once": once})
        previous = [json.loads(x) for x in self.r.lrange(fails_key, 0, -1)]
        job_end: dict[str, str] = {}  # the job's state and reason, if this failure ends it

        def decide(task, job_state):
            if not task or task.get("token") != token or task["state"] not in ("running", "queued"):
                return "stale", None, None
            real = [f for f in previous if not f["lost"]] + ([] if lost else [{"worker": worker, "reason": reason}])
            same_reason_workers = {f["worker"] for f in real if f["reason"] == reason}
            attempts = len(real)
            # (By kind, not reason: each worker's wall clock is its own, and says so in its reason.)
            seen_before = any(f.get("once") for f in previous if not f["lost"])
            give_up = (permanent or attempts >= max_attempts or len(same_reason_workers) >= 2
                       or (once and seen_before) or len(previous) + 1 >= 3 * max_attempts)
            if job_state in TERMINAL:
                give_up = True

            # A task failed for good fails its job in the same transaction: a caller dying after
            # it (a horse killed, Redis gone) must not leave a failed task under a running job,
            # which nothing would ever finish.
            if give_up and job_state not in TERMINAL:
                job_end.update(state="failed", reason=f"{task.get('kind')} task {task_id} failed: {reason}")

            def extra(p):
                p.rpush(fails_key, entry)
                p.srem(running_key, task_id)
                if not lost:
                    p.hincrby(wf_key, worker, worker_fails)
                if job_end:
                    self._end_job(p, job_id, job_end)

            if give_up:
                return "failed", {"state": "failed", "reason": reason, "ended_at": time.time()}, extra
            if requeue_token:
                return "requeued", {"state": "queued", "token": requeue_token, "worker": "",
                                    "reason": reason, "queued_at": time.time()}, extra
            return "retry", {"state": "queued", "worker": "", "reason": reason}, extra

        verdict = self._task_cas(job_id, task_id, decide)
        if verdict == "failed" and job_end:
            self.event(job_id, "job", **job_end)
        if verdict != "stale":
            self.event(job_id, "task", task=task_id, outcome=verdict, reason=reason, worker=worker)
        return verdict

    def worker_failures(self, job_id: str) -> dict[str, int]:
        return {k: int(v) for k, v in self.r.hgetall(self._k(job_id, "worker-fails")).items()}

    # -- frames ----------------------------------------------------------------------------
    def note_windows(self, job_id: str, frame: int, window_keys: set[str]) -> None:
        """Note windows of a frame as stored, and count the new ones (the reconciler's mend for
        notes Redis lost; a task's own note is window_stored)."""
        self.r.eval(_WINDOWS_STORED, 2, self._k(job_id, f"frame:{frame}"), self.job_key(job_id), *sorted(window_keys))

    def window_stored(self, job_id: str, frame: int, window_key: str,
                      record: dict) -> tuple[bool, str | None]:
        """Note a stored window (one round trip). Returns whether this call completed the frame
        (its assembly is due) and the job's state (so the task can stop when it changed)."""
        fkey = self._k(job_id, f"frame:{frame}")
        jkey = self.job_key(job_id)
        p = self.r.pipeline(transaction=True)
        # The job counts its distinct windows stored (`windows_stored`), so a list of jobs shows
        # the same progress as a job's page without counting every frame's set.
        p.eval(_WINDOWS_STORED, 2, fkey, jkey, window_key)
        p.hmget(jkey, ["windows_per_frame", "state"])
        p.xadd(self._k(job_id, "events"), {"type": "window", "data": json.dumps({
            "frame": frame, "window": window_key, "worker": record.get("worker", ""),
            "ms": record.get("render_ms", 0.0)})}, maxlen=EVENTS_MAXLEN, approximate=True)
        count, (total, job_state), _ = p.execute()
        # Several callers may see the frame full; moving the assembly task from waiting to
        # pending is a CAS, so exactly one of them gets to enqueue it.
        due = total is not None and int(count) == int(total) and \
            self._assembly_ready(job_id, assemble_task_id(frame))
        return due, job_state

    def _assembly_ready(self, job_id: str, task_id: str) -> bool:
        def decide(task, job_state):
            if not task or task["state"] != "waiting":
                return False, None, None
            return True, {"state": "pending"}, None

        return self._task_cas(job_id, task_id, decide)

    def frames_stored(self, job_id: str, frame: int) -> set[str]:
        return self.r.smembers(self._k(job_id, f"frame:{frame}"))

    def frame_assembled(self, job_id: str, frame: int) -> bool:
        """Note an assembled frame; True when it was the last one (the finish task is due)."""
        akey = self._k(job_id, "assembled")
        p = self.r.pipeline(transaction=True)
        p.sadd(akey, frame)
        p.scard(akey)
        p.hget(self.job_key(job_id), "frames")
        added, count, total = p.execute()
        if added:
            self.event(job_id, "frame", frame=frame)
        return int(count) == int(total) and self._assembly_ready(job_id, FINISH_TASK)

    def assembled(self, job_id: str) -> set[int]:
        return {int(f) for f in self.r.smembers(self._k(job_id, "assembled"))}

    def progress(self, job_id: str) -> dict[str, Any]:
        plan = self.plan(job_id)
        p = self.r.pipeline(transaction=False)
        for f in plan.frames:
            p.scard(self._k(job_id, f"frame:{f}"))
        counts = p.execute()
        return {
            "windows_done": int(sum(counts)),
            "windows_total": len(plan.windows) * len(plan.frames),
            "frames": {f: int(c) for f, c in zip(plan.frames, counts)},
            "frames_assembled": sorted(self.assembled(job_id)),
        }

    # -- workers ---------------------------------------------------------------------------
    def heartbeat(self, worker: str, info: dict, ttl: float) -> None:
        p = self.r.pipeline(transaction=False)
        p.set(f"{PREFIX}:worker:{worker}", json.dumps({**info, "at": time.time()}), px=int(ttl * 1000))
        p.zadd(f"{PREFIX}:workers", {worker: time.time()})
        p.execute()

    def worker_gone(self, worker: str) -> None:
        p = self.r.pipeline(transaction=False)
        p.delete(f"{PREFIX}:worker:{worker}")
        p.zrem(f"{PREFIX}:workers", worker)
        p.execute()

    def live_workers(self) -> dict[str, dict]:
        names = self.r.zrange(f"{PREFIX}:workers", 0, -1)
        if not names:
            return {}
        values = self.r.mget([f"{PREFIX}:worker:{n}" for n in names])
        alive = {n: json.loads(v) for n, v in zip(names, values) if v}
        dead = [n for n, v in zip(names, values) if not v]
        # Forget names whose heartbeat ran out long ago; the reaper has had its chance.
        stale = [n for n in dead if time.time() - (self.r.zscore(f"{PREFIX}:workers", n) or 0) > 3600]
        if stale:
            self.r.zrem(f"{PREFIX}:workers", *stale)
        return alive

    def is_alive(self, worker: str) -> bool:
        return bool(self.r.exists(f"{PREFIX}:worker:{worker}"))

    # -- events ----------------------------------------------------------------------------
    def event(self, job_id: str, kind: str, **data: Any) -> None:
        self.r.xadd(self._k(job_id, "events"), {"type": kind, "data": json.dumps(data)},
                    maxlen=EVENTS_MAXLEN, approximate=True)

    def events(self, job_id: str, after: str = "0-0", block_ms: int | None = None,
               count: int = 1000) -> list[tuple[str, str, dict]]:
        """Events after id `after`: (id, type, data), oldest first."""
        got = self.r.xread({self._k(job_id, "events"): after}, count=count, block=block_ms)
        out = []
        for _stream, entries in got or []:
            for eid, fields in entries:
                out.append((eid, fields["type"], json.loads(fields["data"])))
        return out

    # -- locks -----------------------------------------------------------------------------
    def try_lock(self, name: str, holder: str, ttl: float) -> bool:
        return bool(self.r.set(f"{PREFIX}:lock:{name}", holder, nx=True, px=int(ttl * 1000)))

    def release_lock(self, name: str) -> None:
        self.r.delete(f"{PREFIX}:lock:{name}")


def _task_fields(kind: str, state: str) -> dict[str, Any]:
    return {"kind": kind, "state": state, "token": "", "worker": "", "attempts": 0, "reason": "",
            "queued_at": "", "started_at": "", "ended_at": ""}
