"""The farm's state machine in a real Redis: tokens fence stale copies, failures are bounded."""

from __future__ import annotations

import redis

from worker.planner import plan_job
from worker.spec import JobSpec
from worker.state import FINISH_TASK, FarmState, assemble_task_id, new_token


def make_job(url: str, job_id: str = "j1") -> tuple[FarmState, object]:
    state = FarmState(redis.Redis.from_url(url))
    spec = JobSpec(scene="office:1", frames=(0, 1), width=64, height=32, window=32, chunk=2)
    plan = plan_job(spec)
    state.create_job(job_id, spec.to_json(), plan, "file:///x", "hiviz-normal")
    return state, plan


def test_only_the_current_token_claims(redis_url):
    state, plan = make_job(redis_url)
    tid = plan.tasks[0].id
    old, new = new_token("j1", tid), new_token("j1", tid)
    assert state.mark_queued("j1", tid, old)
    assert not state.mark_queued("j1", tid, new)  # already queued: a second enqueue is refused
    assert state.claim("j1", tid, new, "w-a") == "stale"
    assert state.claim("j1", tid, old, "w-a") == "ok"
    assert state.claim("j1", tid, old, "w-b") == "stale"  # a duplicate of the same RQ job
    assert state.job_state("j1") == "running"
    assert state.running("j1") == {tid}
    assert state.complete("j1", tid, old)
    assert state.task("j1", tid)["state"] == "done" and not state.running("j1")


def test_frame_assembly_is_due_exactly_once(redis_url):
    state, plan = make_job(redis_url)
    keys = [w.key for w in plan.windows]
    assert state.window_stored("j1", 0, keys[0], {}) == (False, "queued")
    assert not state.window_stored("j1", 0, keys[0], {})[0]  # retried window: counted once
    assert state.window_stored("j1", 0, keys[1], {})[0]
    assert not state.window_stored("j1", 0, keys[1], {})[0]  # a late duplicate does not re-trigger
    assert state.task("j1", assemble_task_id(0))["state"] == "pending"
    assert not state.frame_assembled("j1", 0)
    assert state.frame_assembled("j1", 1)
    assert state.task("j1", FINISH_TASK)["state"] == "pending"
    assert state.job("j1")["windows_stored"] == "2"  # distinct windows, the duplicates not counted


def test_the_windows_stored_counter_of_a_rebuilt_job_and_of_one_without_it(redis_url):
    """A job rebuilt from storage starts its counter at the windows it has; a job created before
    the counter keeps none (the list then counts frames), and no note recreates a deleted job."""
    state = FarmState(redis.Redis.from_url(redis_url))
    spec = JobSpec(scene="office:1", frames=(0, 1), width=64, height=32, window=32, chunk=2)
    plan = plan_job(spec)
    keys = [w.key for w in plan.windows]
    state.create_job("rebuilt", spec.to_json(), plan, "file:///x", "hiviz-normal",
                     frames_stored={0: set(keys), 1: {keys[0]}})
    assert state.job("rebuilt")["windows_stored"] == "3"
    state.window_stored("rebuilt", 1, keys[1], {})
    assert state.job("rebuilt")["windows_stored"] == "4"
    state.create_job("older", spec.to_json(), plan, "file:///x", "hiviz-normal")
    state.r.hdel(state.job_key("older"), "windows_stored")  # as a job from before the counter
    state.window_stored("older", 0, keys[0], {})
    assert "windows_stored" not in state.job("older")
    state.r.delete(state.job_key("gone"))
    state.window_stored("gone", 0, keys[0], {})
    assert state.job("gone") is None


def test_same_failure_on_two_workers_fails_the_job(redis_url):
    state, plan = make_job(redis_url)
    tid = plan.tasks[0].id
    token = new_token("j1", tid)
    state.mark_queued("j1", tid, token)
    state.claim("j1", tid, token, "w-a")
    assert state.record_failure("j1", tid, token, "w-a", "ValueError: broken scene",
                                max_attempts=5) == "retry"
    assert state.claim("j1", tid, token, "w-b") == "ok"  # RQ retries the same job
    assert state.record_failure("j1", tid, token, "w-b", "ValueError: broken scene",
                                max_attempts=5) == "failed"
    assert state.job_state("j1") == "failed"
    assert "broken scene" in state.job("j1")["reason"]
    assert state.worker_failures("j1") == {"w-a": 1, "w-b": 1}


def test_a_failure_that_gets_one_more_try_fails_the_second_time_on_any_worker(redis_url):
    """A task over its wall clock is tried once more (another worker may not hang on it), and
    counts enough against its worker to keep it off the job while another takes it."""
    state, plan = make_job(redis_url)
    tid = plan.tasks[0].id
    token = new_token("j1", tid)
    state.mark_queued("j1", tid, token)
    state.claim("j1", tid, token, "w-a")
    hung = "wall-clock limit of 1800 s exceeded"
    assert state.record_failure("j1", tid, token, "w-a", "OSError: blip", max_attempts=5) == "retry"
    state.claim("j1", tid, token, "w-a")
    assert state.record_failure("j1", tid, token, "w-a", hung, max_attempts=5, once=True,
                                worker_fails=2) == "retry"
    assert state.worker_failures("j1") == {"w-a": 3}
    state.claim("j1", tid, token, "w-b")
    # On another worker, whose own limit says another number: a second time over still.
    assert state.record_failure("j1", tid, token, "w-b", "wall-clock limit of 3600 s exceeded",
                                max_attempts=5, once=True, worker_fails=2) == "failed"
    assert state.job("j1")["reason"].endswith("wall-clock limit of 3600 s exceeded")


def test_lost_workers_requeue_under_a_new_token(redis_url):
    state, plan = make_job(redis_url)
    tid = plan.tasks[0].id
    token = new_token("j1", tid)
    state.mark_queued("j1", tid, token)
    state.claim("j1", tid, token, "w-a")
    fresh = new_token("j1", tid)
    for _ in range(3):  # losing workers is not the task's fault: not a permanent failure
        assert state.record_failure("j1", tid, token, "w-a", "worker lost", max_attempts=3,
                                    lost=True, requeue_token=fresh) == "requeued"
        assert state.claim("j1", tid, fresh, "w-b") == "ok"
        token, fresh = fresh, new_token("j1", tid)
    assert state.job_state("j1") == "running"


def test_pause_and_cancel_stop_claims(redis_url):
    state, plan = make_job(redis_url)
    a, b = plan.tasks[0].id, plan.tasks[1].id
    ta, tb = new_token("j1", a), new_token("j1", b)
    state.mark_queued("j1", a, ta)
    state.mark_queued("j1", b, tb)
    assert state.set_job_state("j1", "paused", expect=("queued", "running"))
    assert state.claim("j1", a, ta, "w") == "paused"
    assert state.task("j1", a)["state"] == "pending"  # resume enqueues it again
    assert state.set_job_state("j1", "cancelled")
    assert state.claim("j1", b, tb, "w") == "cancelled"
    assert not state.set_job_state("j1", "running")  # terminal states are final
    kinds = [e[1] for e in state.events("j1")]
    assert kinds[0] == "job" and kinds.count("job") == 3


def test_heartbeats_expire(redis_url):
    state = FarmState(redis.Redis.from_url(redis_url))
    state.heartbeat("w-a", {"pid": 1}, ttl=0.2)
    assert set(state.live_workers()) == {"w-a"}
    import time
    time.sleep(0.3)
    assert state.live_workers() == {} and not state.is_alive("w-a")
