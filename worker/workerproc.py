"""The farm's RQ worker: `FarmWorker`, and `run_worker` behind `hiviz worker`.

What it adds to rq's forking Worker:
- heavy modules (numpy, OpenImageIO, the compiled core) are imported before the first fork, and
  the job's compiled scene is loaded in the worker process just before forking, so every work
  horse inherits both instead of loading them (rq's "Preload libraries");
- it refuses to start unless Redis runs with `maxmemory-policy noeviction` (evicting keys would
  silently drop farm state);
- per-task caps, enforced from the parent, which keeps serving afterwards: the work horse gets an
  RLIMIT_DATA of its current data size plus `task_memory_mb` (allocations past it raise
  MemoryError) and is killed if its private memory passes the cap anyway; a horse still running
  `task_timeout` + 5 s after it started is killed (rq's own hard limit is timeout + 60 s, and its
  in-horse alarm cannot interrupt a long call into the core). The memory cap fails the task with
  the reason; the wall clock gives it one more try, by another worker while one is alive (the
  host may be the one at fault), and fails it the second time;
- a horse killed from outside (the OOM killer) fails its attempt with that reason and is retried
  at once;
- SIGTERM (warm shutdown): the horse is told to hand back its task at the next frame boundary
  (frames already rendered are kept), then the worker exits; a second SIGTERM is a cold shutdown;
- the work horse dies with its worker (PR_SET_PDEATHSIG), so a lost worker leaves no orphan
  rendering unsupervised;
- a maintenance thread: heartbeats, reaper, reconciler (`worker.reaper`).
"""

from __future__ import annotations

import ctypes
import logging
import os
import signal
import socket
import sys
import time
import uuid

import psutil
import redis
from rq import Worker

from worker.dispatch import ALL_QUEUES
from worker.reaper import Maintenance
from worker.settings import FarmSettings, get_settings, without_password
from worker.state import Failure, FarmState, wait_for_redis, wall_clock_failure

log = logging.getLogger("hiviz.worker")
HARD_LIMIT_GRACE_S = 5.0
BACKSTOP_SLACK_MB = 128
PR_SET_PDEATHSIG = 1


class WorkerStartError(RuntimeError):
    """Why a worker cannot serve the farm, said in one line before it takes any task."""


class RedisPolicyError(WorkerStartError):
    pass


def check_storage(settings: FarmSettings) -> None:
    """Refuse a storage the worker cannot write: a worker that starts anyway takes tasks only to
    fail them, and wins the reconciler's turn only to crash in it, pass after pass."""
    from worker.storage import Storage

    probe = f"workers/.probe-{uuid.uuid4().hex}"
    try:
        storage = Storage(settings.storage_url, settings.storage_options)
        storage.write_bytes(probe, b"")
        storage.delete(probe)
    except Exception as exc:  # noqa: BLE001 (an unknown protocol, a missing endpoint, a read-only disk...)
        raise WorkerStartError(f"storage {settings.storage_url!r} is not usable: {type(exc).__name__}: {exc}") from None


def check_redis_policy(conn: redis.Redis) -> None:
    """Refuse a Redis that may evict keys."""
    try:
        policy = conn.config_get("maxmemory-policy").get("maxmemory-policy")
    except redis.exceptions.ResponseError:  # CONFIG disabled (managed Redis): INFO says it too
        policy = conn.info("memory").get("maxmemory_policy")
    if isinstance(policy, bytes):
        policy = policy.decode()
    if policy != "noeviction":
        raise RedisPolicyError(
            f"Redis runs with maxmemory-policy {policy!r}; the farm needs 'noeviction' (evicted keys "
            "would lose jobs). Start redis-server with --maxmemory-policy noeviction or set it "
            "with CONFIG SET maxmemory-policy noeviction.")


def preload() -> None:
    """Import what every task needs, once, before the first fork; and compile the report's
    templates, which each finish task's horse would otherwise compile again (about 55 ms)."""
    import numpy  # noqa: F401
    import OpenImageIO  # noqa: F401

    import renderer.camera_path
    import renderer.outputs
    import worker.assemble
    import worker.tasks  # noqa: F401
    from worker.report.figures import warm_report_templates

    warm_report_templates()
    try:
        import renderer.render  # noqa: F401
        from renderer import _core  # noqa: F401
    except ImportError as exc:  # the worker can still assemble; renders will fail with this
        log.warning("compiled core not importable: %s", exc)


class FarmWorker(Worker):
    def __init__(self, *args, settings: FarmSettings | None = None, **kwargs):
        kwargs.setdefault("job_monitoring_interval", 1)
        super().__init__(*args, **kwargs)
        self.settings = settings or get_settings()
        self._kill: Failure | None = None  # why _enforce_limits killed the horse
        self._current: dict | None = None
        self._horse_started = 0.0
        self._plan: tuple[str, object] = ("", None)  # the last job's plan, for its tasks' cameras
        self.maintenance: Maintenance | None = None

    # -- lifecycle -------------------------------------------------------------------------
    def work(self, *args, **kwargs):
        check_redis_policy(self.connection)
        url = self.settings.redis_url
        self.maintenance = Maintenance(self.name, url, current_task=lambda: self._current,
                                       queues=[q.name for q in self.queues])
        self.maintenance.beat()
        self.maintenance.start()
        try:
            return super().work(*args, **kwargs)
        finally:
            self.maintenance.stop()

    def unsubscribe(self):
        """rq joins its pub/sub thread without a timeout, and with redis-py 8 that thread can sit
        in get_message for its full 60 s sleep once unsubscribed: bound the wait (it is a daemon)."""
        if self.pubsub_thread:
            self.pubsub_thread.stop(timeout=0.5)
            try:
                self.pubsub.unsubscribe()
                self.pubsub.close()
            except redis.exceptions.RedisError:
                pass

    def request_stop(self, signum, frame):
        # Warm shutdown: let the horse hand its task back at the next frame boundary.
        self._stop_requested = True  # even if rq swallows StopRequested during its maintenance
        if self.horse_pid:
            try:
                os.kill(self.horse_pid, signal.SIGUSR1)
            except ProcessLookupError:
                pass
        super().request_stop(signum, frame)

    # -- one task --------------------------------------------------------------------------
    def execute_job(self, job, queue):
        self._kill = None
        job_id, task_id = (job.args + ("", ""))[:2] if job.args else ("", "")
        self._current = {"job": job_id, "task": task_id, "since": time.time()}
        self._warm_scene(job_id, task_id)
        # The wall-clock limit is this worker's (HIVIZ_TASK_TIMEOUT where it runs), not the one
        # of whichever process queued the task (the API, a client, another worker).
        job.timeout = self.settings.task_timeout
        try:
            super().execute_job(job, queue)
        except redis.exceptions.ConnectionError as exc:  # BusyLoadingError too: Redis restarting
            # rq would quit its loop here. Let the horse finish (its task records what it can;
            # the reaper and reconciler mend the rest), wait for Redis, and keep serving.
            log.warning("Redis lost during task %s/%s (%s); waiting for it", job_id, task_id, exc)
            if self.horse_pid:
                try:
                    os.waitpid(self.horse_pid, 0)
                except ChildProcessError:
                    pass
                self._horse_pid = 0
            wait_for_redis(self.connection)
        finally:
            self._current = None

    def _warm_scene(self, job_id: str, task_id: str = "") -> None:
        """Load the job's scene here, before the fork, so horses inherit it, and the cameras of
        the task's frames (kept for the job's next tasks on this worker)."""
        if not job_id:
            return
        try:
            from worker.scenes import SCENES
            from worker.spec import JobSpec
            from worker.storage import Storage

            state = FarmState(self.connection)
            raw = state.r.hget(state.job_key(job_id), "spec")
            storage_url = state.r.hget(state.job_key(job_id), "storage_url")
            if raw:
                spec = JobSpec.load(raw)
                loaded = SCENES.get(spec.scene, Storage(storage_url, self.settings.storage_options),
                                    self.settings.cache_dir)
                from renderer.render import prepare_process

                prepare_process(loaded.core, spec.algorithm)  # horses inherit it
                if task_id.startswith("r"):
                    from worker.windows import JobCameras

                    if self._plan[0] != job_id:  # one plan read per job, not per task
                        self._plan = (job_id, state.plan(job_id))
                    cameras = JobCameras.of(spec, loaded.scene)
                    for frame in self._plan[1].task(task_id).frames:
                        cameras.at(frame)
        except Exception as exc:  # noqa: BLE001 (the horse loads it again and fails with the reason)
            log.warning("could not preload the scene of job %s: %s", job_id, exc)

    def fork_work_horse(self, job, queue):
        self._horse_started = time.monotonic()
        super().fork_work_horse(job, queue)

    def main_work_horse(self, job, queue):
        _die_with_parent()
        if self.settings.horse_nice:
            os.nice(self.settings.horse_nice)
        try:
            from renderer.render import keep_freed_blocks

            keep_freed_blocks()  # the horse renders window after window; it exits after its task
        except ImportError:  # no compiled core: the horse can still assemble
            pass
        from worker import tasks

        signal.signal(signal.SIGUSR1, lambda *_: tasks.STOP_REQUESTED.set())
        if self._stop_requested:
            # SIGTERM came before the fork, while the worker loaded the task's scene (rq raised
            # StopRequested into _warm_scene, which went on): hand the task back before a frame.
            tasks.STOP_REQUESTED.set()
        super().main_work_horse(job, queue)

    def maintain_heartbeats(self, job, execution):
        super().maintain_heartbeats(job, execution)
        self._enforce_limits(job)

    def _enforce_limits(self, job) -> None:
        if not self.horse_pid:
            return
        elapsed = time.monotonic() - self._horse_started
        timeout = self.settings.task_timeout  # (also job.timeout: execute_job set it)
        if elapsed > timeout + HARD_LIMIT_GRACE_S:
            self._kill = wall_clock_failure(self.settings)
        else:
            try:
                uss = psutil.Process(self.horse_pid).memory_full_info().uss
            except (psutil.NoSuchProcess, psutil.AccessDenied):
                return
            # The horse's own RLIMIT_DATA (set by the task) is the cap; this is the backstop for
            # memory it does not count, with slack for pages copied-on-write from the parent.
            cap = self.settings.task_memory_mb * 2**20 * 1.5 + BACKSTOP_SLACK_MB * 2**20
            if uss > cap:
                self._kill = Failure(f"memory limit of {self.settings.task_memory_mb} MiB exceeded "
                                     f"({uss / 2**20:.0f} MiB private)", permanent=True)
        if self._kill:
            log.warning("killing work horse %s: %s", self.horse_pid, self._kill.reason)
            self.kill_horse(signal.SIGKILL)

    def handle_work_horse_killed(self, job, retpid, ret_val, rusage):
        """Record why the horse died; retry at once unless a cap was exceeded (a memory cap fails
        the task, the wall clock gets one more try by another worker)."""
        if ret_val is not None and os.WIFSIGNALED(ret_val):
            how = f"signal {signal.Signals(os.WTERMSIG(ret_val)).name}"
        else:
            how = f"exit status {os.waitstatus_to_exitcode(ret_val) if ret_val is not None else '?'}"
        failure = self._kill or Failure(f"work horse died ({how}; out of memory?)")
        if len(job.args) >= 3:
            job_id, task_id, token = job.args[:3]
            outcome = record_horse_death(FarmState(self.connection), job_id, task_id, token, self.name,
                                         failure.reason, **failure.counting(self.settings))
            log.warning("task %s/%s: %s -> %s", job_id, task_id, failure.reason, outcome)
            if outcome == "recorded":
                pass  # the horse counted this attempt itself; RQ retries it as the horse said
            elif outcome != "retry":
                job.retries_left = 0  # failed for good, or stale: RQ must not run it again
            else:
                # At once, first in line: the task did nothing wrong (a worker lost it), or
                # it hung here and gets its one more try, from another worker if one is alive.
                job.retry_intervals = [0]
                job.enqueue_at_front_on_retry = True
            if outcome == "failed":
                from worker.dispatch import Farm

                Farm(self.settings.redis_url, self.settings).job_failed(job_id)
        super().handle_work_horse_killed(job, retpid, ret_val, rusage)


def record_horse_death(state, job_id: str, task_id: str, token: str, worker: str, reason: str,
                       **counting) -> str:
    """Count a dead horse's attempt: record_failure's outcome, or 'recorded' when the horse had
    already counted this attempt (its task code filed a failure for a retry under the same
    token, then the horse was killed before it exited): counting it again would make one
    attempt two, and a healthy job fail one failure early."""
    task = state.task(job_id, task_id)
    if task.get("token") == token and task.get("state") == "queued":
        return "recorded"
    return state.record_failure(job_id, task_id, token, worker, reason, **counting)


def claim_worker_name(conn: redis.Redis, name: str, settings: FarmSettings) -> None:
    """A fixed --name (a service that restarts its worker under one name) is free once the
    farm's lease on it ran out: its last holder is dead, and RQ's record of it, which RQ keeps
    for minutes and which made RQ refuse the name with a traceback, may go (run_worker's
    _forget_rq_worker, before each registration). While the lease
    lives, a worker of that name is alive: WorkerStartError, in one line. (The lease is the one
    proof of life: a worker cut off from Redis longer than its TTL, or two started under one
    name at the same instant, could share it. Names are the operator's to keep apart.)"""
    state = FarmState(conn)
    deadline = time.monotonic() + settings.heartbeat_ttl + 2
    if name in state.live_workers():
        log.warning("the name %r has a live lease (a worker of that name, or the last one's, up to "
                    "%.0f s after it died): waiting for it to run out", name, settings.heartbeat_ttl)
    while name in state.live_workers():
        if time.monotonic() > deadline:
            raise WorkerStartError(f"a live worker is named {name!r} already (its heartbeat is "
                                   "fresh): give this one another --name")
        time.sleep(0.5)


def _forget_rq_worker(conn: redis.Redis, name: str) -> None:
    """Mark RQ's record of a worker of this name dead, so that a worker may register under it."""
    key = Worker.redis_worker_namespace_prefix + name
    if conn.exists(key) and not conn.hexists(key, "death"):
        conn.hset(key, "death", "superseded by a worker of the same name")


def _die_with_parent() -> None:
    try:
        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        libc.prctl(PR_SET_PDEATHSIG, signal.SIGKILL)
    except OSError:
        pass


def farm_queues(given: list[str] | None) -> list[str]:
    """The queues to serve, in priority order: the names given (repeated or comma-separated), all
    of the farm's queues by default. WorkerStartError for a name no job is queued on: a worker
    listening there would wait for ever."""
    names = [n.strip() for item in given or [] for n in item.split(",") if n.strip()]
    unknown = [n for n in names if n not in ALL_QUEUES]
    if unknown:
        raise WorkerStartError(f"no such queue {unknown[0]!r}; the farm's queues are "
                               f"{', '.join(ALL_QUEUES)} (repeat --queues or separate them by commas)")
    return names or list(ALL_QUEUES)


def run_worker(queues: list[str] | None = None, redis_url: str | None = None, name: str | None = None,
               burst: bool = False, log_level: str = "INFO") -> bool:
    queues = farm_queues(queues)
    settings = get_settings()
    url = redis_url or settings.redis_url or "redis://127.0.0.1:6379/0"
    # Horses and helper connections read the URL from the settings.
    os.environ["HIVIZ_REDIS_URL"] = url
    get_settings.cache_clear()
    settings = get_settings()
    conn = redis.Redis.from_url(url)
    try:
        # A farm's processes start in any order (Redis may still be loading its AOF): wait a
        # while rather than exit into a restart loop. A refused password fails at once.
        if settings.redis_start_wait:
            try:
                conn.ping()
            except redis.exceptions.ConnectionError as exc:
                if isinstance(exc, redis.exceptions.AuthenticationError):
                    raise
                log.warning("waiting up to %.0f s for Redis at %s (%s)", settings.redis_start_wait,
                            without_password(url), exc)
                wait_for_redis(conn, settings.redis_start_wait)
        check_redis_policy(conn)
    except redis.exceptions.RedisError as exc:
        raise WorkerStartError(f"Redis at {without_password(url)} is not reachable: {exc}") from None
    if "HIVIZ_STORAGE_URL" in os.environ:
        from worker.dispatch import Farm

        check_storage(settings)  # before telling every client of the farm about it
        Farm(url, settings).register_storage()
    preload()
    if name:
        claim_worker_name(conn, name, settings)
    name = name or f"{socket.gethostname()}.{os.getpid()}.{uuid.uuid4().hex[:4]}"
    while True:
        _forget_rq_worker(conn, name)  # ours: from this process's previous loop, if any
        worker = FarmWorker(queues, connection=conn, settings=settings, name=name)
        worked = worker.work(burst=burst, logging_level=log_level, with_scheduler=False)
        if burst or worker._stop_requested:
            return worked
        # rq's loop ends on errors it does not handle (a Redis restart at the wrong moment):
        # a farm worker is not lost for that; wait for Redis and serve again.
        log.warning("worker loop ended unexpectedly; restarting it")
        time.sleep(1.0)
        wait_for_redis(conn)


def main(argv: list[str] | None = None) -> int:
    import argparse

    parser = argparse.ArgumentParser(prog="python -m worker.workerproc")
    parser.add_argument("--queues", nargs="*", default=None)
    parser.add_argument("--url", default=None)
    parser.add_argument("--name", default=None)
    parser.add_argument("--burst", action="store_true")
    args = parser.parse_args(argv)
    try:
        run_worker(args.queues, args.url, args.name, args.burst)
    except WorkerStartError as exc:
        print(f"hiviz worker: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
