"""Losing workers, work horses and Redis mid-job: the job still completes, identically.

Workers are killed with real signals; Redis is a real redis-server restarted (AOF on) or flushed.
"""

from __future__ import annotations

import os
import signal
import time
from pathlib import Path

import psutil

from tests.farm.conftest import wait_for
from tests.farm.helpers import assert_same_frames, reference, wait_job, windows_done
from worker.spec import JobSpec

# About 0.5 s per task (two windows of 64 x 64 at 64 samples over 8 frames): long enough to be
# caught mid-task.
SLOW = JobSpec(scene="office:3", frames=(0, 15), width=128, height=64, samples=64, window=64, chunk=8)
BOUND_S = 60.0


def job_dir(harness, job_id: str) -> Path:
    return Path(harness.storage_url[len("file://"):]) / "jobs" / job_id


def running_on(state, job_id: str, worker: str) -> str | None:
    """A task of the job that `worker` is running and has already stored a frame of."""
    for tid in state.running(job_id):
        task = state.task(job_id, tid)
        if task.get("worker") != worker or not tid.startswith("r"):
            continue
        plan = state.plan(job_id)
        t = plan.task(tid)
        key = plan.windows[t.window].key
        if key in state.frames_stored(job_id, t.frames[0]):
            return tid
    return None


def start_slow_job(harness, workers: int = 2):
    """`workers` workers alive, then the SLOW job submitted: (the workers, the farm's state, job id)."""
    started = [harness.start_worker() for _ in range(workers)]
    harness.wait_workers_alive()
    farm = harness.farm()
    return started, farm.state, farm.submit(SLOW)


def test_sigkilled_worker_task_runs_again_elsewhere_within_the_bound(harness, tmp_path):
    victim, survivor = harness.start_worker(), harness.start_worker()
    harness.wait_workers_alive()
    farm = harness.farm()
    job_id = farm.submit(SLOW)
    state = farm.state
    tid = wait_for(lambda: running_on(state, job_id, victim.name), 60, "a task mid-way on w1", harness,
                   interval=0.02)
    os.kill(victim.proc.pid, signal.SIGKILL)  # its work horse dies with it (PDEATHSIG)
    killed_at = time.time()
    victim.proc.wait(10)
    # The task goes back on the queue, and another worker picks it up, well within the bound.
    wait_for(lambda: state.task(job_id, tid).get("worker") == survivor.name or
             state.task(job_id, tid).get("state") == "done", BOUND_S, "the task on w2", harness)
    picked_up = float(state.task(job_id, tid)["started_at"])
    assert picked_up - killed_at < BOUND_S
    lost = [f for f in state.failures(job_id, tid) if f["lost"]]
    assert lost and lost[0]["worker"] == victim.name and "lost" in lost[0]["reason"]
    assert wait_job(state, job_id, 120, harness) == "finished"
    assert_same_frames(job_dir(harness, job_id), reference(SLOW, tmp_path), SLOW.frame_list())


def test_killed_work_horse_is_retried_at_once(harness, tmp_path):
    worker = harness.start_worker()
    harness.wait_workers_alive()
    farm = harness.farm()
    job_id = farm.submit(SLOW)
    state = farm.state
    tid = wait_for(lambda: running_on(state, job_id, worker.name), 60, "a task mid-way", harness,
                   interval=0.02)
    horses = worker.horse_pids()
    assert horses
    # The horse renders at the settings' niceness; the worker (heartbeats, reaper) does not.
    assert psutil.Process(horses[0]).nice() == harness.settings().horse_nice > 0
    assert psutil.Process(worker.proc.pid).nice() == 0
    os.kill(horses[0], signal.SIGKILL)  # as the OOM killer would
    killed_at = time.time()
    wait_for(lambda: state.failures(job_id, tid), 10, "the failure to be recorded", harness)
    failure = state.failures(job_id, tid)[0]
    assert "work horse died" in failure["reason"] and "SIGKILL" in failure["reason"]
    # Retried at once (no backoff), by the same worker, which keeps serving.
    wait_for(lambda: state.task(job_id, tid).get("state") in ("running", "done") and
             float(state.task(job_id, tid)["started_at"]) > killed_at, 10, "the retry", harness)
    assert wait_job(state, job_id, 120, harness) == "finished"
    assert worker.proc.poll() is None
    assert_same_frames(job_dir(harness, job_id), reference(SLOW, tmp_path), SLOW.frame_list())


def test_redis_restart_mid_job_loses_nothing_and_its_follower_waits(harness, redis_server, tmp_path):
    """The job always came through; `hiviz render --farm`, which follows it in Redis, exited
    with "Connection closed by server" and left it behind (found by the reliability helper)."""
    import threading

    from worker.client import follow

    _, state, job_id = start_slow_job(harness)
    followed: dict = {}

    def follow_it():
        try:
            followed["state"] = follow(harness.farm(), job_id, progress=False, timeout=180)
        except Exception as exc:  # noqa: BLE001 (reported by the assertion below)
            followed["error"] = repr(exc)

    follower = threading.Thread(target=follow_it, daemon=True)
    follower.start()
    wait_for(lambda: windows_done(state, job_id) >= 3, 60, "first windows", harness)
    redis_server.restart()  # SIGTERM: the append-only file is flushed; then read back
    assert wait_job(state, job_id, 120, harness) == "finished"
    follower.join(60)
    assert followed == {"state": "finished"}
    assert_same_frames(job_dir(harness, job_id), reference(SLOW, tmp_path), SLOW.frame_list())


def test_job_redis_lost_entirely_is_rebuilt_from_its_manifest(harness, redis_url, tmp_path):
    import redis

    for _ in range(2):
        harness.start_worker()
    harness.wait_workers_alive()
    farm = harness.farm()
    job_id = farm.submit(SLOW)
    state = farm.state
    wait_for(lambda: len(state.assembled(job_id)) >= 1, 60, "a first frame", harness)
    redis.Redis.from_url(redis_url).flushall()  # every key gone: queues, farm state, workers
    # The reconciler finds the job in storage (active/, job.json, plan.json, parts, timing).
    wait_for(lambda: state.job_exists(job_id), 30, "the job rebuilt", harness)
    assert wait_job(state, job_id, 120, harness) == "finished"
    assert_same_frames(job_dir(harness, job_id), reference(SLOW, tmp_path), SLOW.frame_list())


def test_sigterm_hands_the_task_back_and_the_worker_exits(harness, tmp_path):
    leaving = harness.start_worker()
    harness.start_worker()  # takes the task handed back
    harness.wait_workers_alive()
    farm = harness.farm()
    job_id = farm.submit(SLOW)
    state = farm.state
    tid = wait_for(lambda: running_on(state, job_id, leaving.name), 60, "a task mid-way on w1",
                   harness, interval=0.02)
    leaving.proc.send_signal(signal.SIGTERM)
    assert leaving.proc.wait(15) == 0  # at the next frame boundary, not after the whole chunk
    assert not [f for f in state.failures(job_id, tid)]  # handed back, not failed
    assert wait_job(state, job_id, 120, harness) == "finished"
    assert_same_frames(job_dir(harness, job_id), reference(SLOW, tmp_path), SLOW.frame_list())


def test_sigterm_while_the_worker_loads_the_tasks_scene_hands_the_task_back(harness, tmp_path):
    """A SIGTERM while the worker loaded a task's scene, before it forked the work horse, was
    lost (rq raised it into the scene's preload, which went on): the horse rendered the whole
    chunk, past a compose stop_grace_period (found by the deployment helper). The flat office
    takes seconds to build, time enough to be caught loading."""
    import json

    spec = JobSpec(scene="office-flat:3", frames=(0, 3), width=64, height=64, window=64, chunk=4)
    leaving = harness.start_worker()
    harness.wait_workers_alive()
    farm = harness.farm()
    job_id = farm.submit(spec)
    wait_for(lambda: f"hiviz {job_id} r0000-0000" in leaving.log.read_text(), 60, "the task taken",
             harness, interval=0.01)
    leaving.proc.send_signal(signal.SIGTERM)
    assert leaving.proc.wait(60) == 0
    state = farm.state
    assert not state.frames_stored(job_id, 0), "the leaving worker rendered its task"
    assert state.task(job_id, "r0000-0000")["state"] == "queued"
    staying = harness.start_worker()
    assert wait_job(state, job_id, 120, harness) == "finished"
    windows = json.loads((job_dir(harness, job_id) / "windows.json").read_text())
    assert {w["worker"] for w in windows["windows"]} == {staying.name}, windows


def test_a_worker_over_its_failure_limit_still_works_when_no_other_takes_the_jobs_queue(harness, tmp_path):
    """A worker that failed a job twice leaves its tasks to a healthier one. When the only other
    live worker served the high queue alone, the normal job's tasks went round the first worker
    for ever, handed back every second, and the job never moved (found by the reliability
    helper). Workers now say their queues in their heartbeats."""
    farm = harness.farm()
    job_id = farm.submit(SLOW)
    high_only = harness.start_worker("--queues", "hiviz-high")  # w1
    harness.wait_workers_alive()
    farm.state.r.hset(farm.state._k(job_id, "worker-fails"), "w2", 2)  # w2 failed it twice before
    failing = harness.start_worker()  # w2: every queue
    harness.wait_workers_alive()
    assert wait_job(farm.state, job_id, 120, harness) == "finished", harness.logs()
    assert "banned" not in failing.log.read_text()
    assert high_only.proc.poll() is None
    assert_same_frames(job_dir(harness, job_id), reference(SLOW, tmp_path), SLOW.frame_list())


def test_a_frame_redis_forgot_assembling_is_not_assembled_again_from_dropped_parts(harness, tmp_path):
    """Redis can lose its last second of writes (appendfsync everysec and a crash, or a lagging
    replica): here, that frame 0 was assembled. Its files are stored, its timing file last, and
    its parts dropped; the reaper re-queued the assembly, which read the parts and failed the
    job for good (found by the reliability helper). The lost writes are reverted by hand."""
    _, state, job_id = start_slow_job(harness)
    wait_for(lambda: 0 in state.assembled(job_id), 60, "frame 0 assembled", harness, interval=0.02)
    harness.stop()  # warm: running tasks are handed back
    assert (job_dir(harness, job_id) / "timing" / "0000.json").exists()
    assert not (job_dir(harness, job_id) / "parts" / "0000").exists()
    state.r.srem(state._k(job_id, "assembled"), 0)
    state.r.hset(state.task_key(job_id, "a000000"), mapping={
        "state": "running", "worker": "w1", "token": "lost-token", "started_at": time.time() - 1, "ended_at": ""})
    state.r.sadd(state._k(job_id, "running"), "a000000")
    state.r.hdel(state._k(job_id, "assembly"), "0")
    harness.start_worker()
    assert wait_job(state, job_id, 120, harness) == "finished", state.job(job_id).get("reason")
    assert_same_frames(job_dir(harness, job_id), reference(SLOW, tmp_path), SLOW.frame_list())


def test_a_stopped_worker_resumed_after_its_task_was_taken_over_writes_nothing(harness, tmp_path):
    """A worker and its work horse stopped (SIGSTOP: a stalled VM) lose their lease; another
    worker renders the task and the job finishes. Resumed, the horse went on rendering its chunk
    and left parts in the finished job's folder for good (found by the reliability helper)."""
    (victim, _), state, job_id = start_slow_job(harness)  # the other takes the task over
    wait_for(lambda: running_on(state, job_id, victim.name), 60, "a task mid-way on w1", harness, interval=0.02)
    stopped = [victim.proc.pid, *victim.horse_pids()]
    for pid in stopped:
        os.kill(pid, signal.SIGSTOP)
    try:
        assert wait_job(state, job_id, 120, harness) == "finished"
    finally:
        for pid in stopped:
            os.kill(pid, signal.SIGCONT)
    time.sleep(4)  # the resumed horse's next frame, at most
    assert not list((job_dir(harness, job_id) / "parts").rglob("*.part"))
    assert_same_frames(job_dir(harness, job_id), reference(SLOW, tmp_path), SLOW.frame_list())
