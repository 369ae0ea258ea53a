"""Jobs on a real farm: a real redis-server and worker processes.

What a user sees: a job's frames equal the local render and the whole-frame render bit for bit;
cancel, pause, resume and retry do what they say; broken jobs fail with the reason and stop.
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import redis

from renderer.camera_path import camera_of
from renderer.outputs import FrameImages, write_outputs
from renderer.pack import write_pack
from renderer.render import render_frame
from renderer.scenes import load_scene_spec
from tests.farm.conftest import wait_for
from tests.farm.helpers import (
    assert_same_frames,
    job_json,
    reference,
    wait_job,
    windows_done,
)
from worker.client import submit_and_follow
from worker.dispatch import ALL_QUEUES
from worker.spec import JobSpec
from worker.windows import camera_path_of, render_options
from worker.workerproc import RedisPolicyError, check_redis_policy

# Slow enough per task (about 1 s) that a job can be caught mid-way.
SLOW = {"scene": "office:3", "width": 128, "height": 128, "samples": 64, "window": 64}


def storage_root(harness) -> Path:
    return Path(harness.storage_url[len("file://"):])


def test_two_workers_render_a_scene_pack_bit_identical_to_local_and_whole_frames(harness, tmp_path):
    scene = load_scene_spec("office:2")
    core = scene.to_core()
    pack = write_pack(scene, tmp_path / "office2.hvpack", core.octree_blob())
    (storage_root(harness) / "scenes").mkdir(parents=True)
    (storage_root(harness) / "scenes" / "office2.hvpack").write_bytes(pack.read_bytes())
    for _ in range(2):
        harness.start_worker()
    harness.wait_workers_alive()

    spec = JobSpec(scene="scenes/office2.hvpack", frames=(0, 11), width=64, height=64, window=32, chunk=3)
    out = tmp_path / "out"
    job = submit_and_follow(spec, harness.redis_url, out, progress=False, timeout=120)
    assert job["state"] == "finished"
    assert set(job["timing"]["workers"]) == {"w1", "w2"}  # both workers took tasks

    local = reference(spec.model_copy(update={"scene": str(pack)}), tmp_path)
    assert_same_frames(out, local, range(12))
    # And the whole frame, rendered in one piece by the core, written by the same writer.
    whole = tmp_path / "whole"
    path = camera_path_of(spec, scene)
    for f in range(12):
        result = render_frame(core, camera_of(path, f, 64, 64), render_options(spec))
        write_outputs(whole, f, FrameImages.of(result), [])
    assert_same_frames(out, whole, range(12))

    for name in ("windows.json", "job.json", "report.html", "archive.zip", "stats/0011.json",
                 "work/0000.png", "work/0000.exr", "frames/0005.png"):
        assert (out / name).exists(), name
    assert not (out / "parts").exists()


def test_report_has_a_heatmap_cell_per_window_and_nothing_remote(harness, tmp_path):
    harness.start_worker()
    spec = JobSpec(scene="office:1", frames=(0, 2), width=96, height=64, window=32, chunk=3)
    out = tmp_path / "out"
    submit_and_follow(spec, harness.redis_url, out, progress=False, timeout=60)
    html = (out / "report.html").read_text()
    # The dashboard's job page, standalone: every window of every frame is in its embedded
    # records (the heatmap draws one cell per record) with the timing of windows.json.
    embedded = re.search(r'<script type="application/json" id="hiviz-job">(.*?)</script>', html, re.DOTALL)
    view = json.loads(embedded.group(1))
    windows = json.loads((out / "windows.json").read_text())["windows"]
    assert view["windows_per_frame"] == 6 and len(windows) == 6 * 3
    for w in windows:
        assert view["records"][str(w["frame"])][str(w["window"])]["ms"] == w["render_ms"]
    assert 'href="frames/0000.png"' in html or "frames/0000.png" in html  # previews, relative
    assert not re.search(r'(src|href)="(https?:)?//', html)


def test_cancel_stops_queued_and_running_tasks(harness, tmp_path):
    for _ in range(2):
        harness.start_worker()
    harness.wait_workers_alive()
    farm = harness.farm()
    spec = JobSpec(**SLOW, frames=(0, 47), chunk=4)
    job_id = farm.submit(spec)
    state = farm.state
    wait_for(lambda: windows_done(state, job_id) >= 4, 60, "first windows", harness)
    assert farm.cancel(job_id)
    wait_for(lambda: not state.running(job_id), 10, "running tasks to stop", harness)
    done = windows_done(state, job_id)
    time.sleep(1.5)
    assert windows_done(state, job_id) == done  # nothing renders after cancel
    assert done < 4 * 48
    assert state.job_state(job_id) == "cancelled"
    rq = redis.Redis.from_url(harness.redis_url)
    assert sum(rq.llen(f"rq:queue:{q}") for q in ALL_QUEUES) == 0
    assert job_json(storage_root(harness), job_id)["state"] == "cancelled"
    # Its unstitched windows are deleted (it never runs again); its stitched frames stay.
    folder = storage_root(harness) / "jobs" / job_id
    assert (folder / "job.json").exists() and not any((folder / "parts").rglob("*.part"))
    assembled = state.assembled(job_id)
    assert all((folder / "frames" / f"{f:04d}.exr").exists() for f in assembled)


def test_pause_holds_the_job_and_resume_finishes_it_identically(harness, tmp_path):
    for _ in range(2):
        harness.start_worker()
    harness.wait_workers_alive()
    farm = harness.farm()
    spec = JobSpec(**SLOW, frames=(0, 11), chunk=3)
    job_id = farm.submit(spec)
    state = farm.state
    wait_for(lambda: windows_done(state, job_id) >= 2, 60, "first windows", harness)
    assert farm.pause(job_id)
    wait_for(lambda: not state.running(job_id), 10, "running tasks to pause", harness)
    held = windows_done(state, job_id)
    time.sleep(1.5)
    assert windows_done(state, job_id) == held and state.job_state(job_id) == "paused"
    assert held < 4 * 12
    assert farm.resume(job_id) > 0
    assert wait_job(state, job_id, 120, harness) == "finished"
    out = storage_root(harness) / "jobs" / job_id
    assert_same_frames(out, reference(spec, tmp_path), range(12))


def test_resumed_tasks_are_queued_chunk_by_chunk(harness):
    """After a pause, resume queued the render tasks sorted by id, window by window, so no frame
    was completed before the last window's turn (found by the dashboard helper). They go back in
    the plan's order: every window of the first frames first. No worker runs here."""
    farm = harness.farm()
    job_id = farm.submit(JobSpec(scene="office:1", frames=(0, 5), width=64, height=64, window=32, chunk=2))
    state = farm.state
    rq = redis.Redis.from_url(harness.redis_url)
    for q in ALL_QUEUES:
        rq.delete(f"rq:queue:{q}")
    for tid, task in state.tasks(job_id).items():  # as a pause files them when claimed
        if tid.startswith("r"):
            assert state.release(job_id, tid, task["token"], "pending")
    assert farm.pause(job_id) and farm.resume(job_id) == 12
    from rq import Queue

    order = [j.args[1] for q in ALL_QUEUES for j in Queue(q, connection=rq).get_jobs()]
    assert order == [t.id for t in farm.plan(job_id).tasks]
    assert order[:4] == ["r0000-0000", "r0001-0000", "r0002-0000", "r0003-0000"]


def test_retry_runs_only_what_a_failed_job_left_undone(harness, tmp_path):
    for _ in range(2):
        harness.start_worker()
    harness.wait_workers_alive()
    farm = harness.farm()
    spec = JobSpec(scene="office:2", frames=(0, 11), width=64, height=64, window=32, chunk=6)
    job_id = "retrytest"
    # A file where frame 8's parts folder must go: every window of frame 8 fails to store.
    blocker = storage_root(harness) / "jobs" / job_id / "parts" / "0008"
    blocker.parent.mkdir(parents=True)
    blocker.write_text("in the way")
    farm.submit(spec, job_id=job_id)
    state = farm.state
    assert wait_job(state, job_id, 60, harness) == "failed"
    assert "0008" in state.job(job_id)["reason"]
    stored_before = {f: state.frames_stored(job_id, f) for f in (6, 7)}
    before = state.tasks(job_id)
    done_before = {tid: t["started_at"] for tid, t in before.items() if t["state"] == "done"}
    assert any(tid.startswith("a") for tid in done_before)  # frames 0-5 were assembled

    blocker.unlink()
    t_retry = time.time() - float(state.job(job_id)["created_at"])
    assert farm.retry_failed(job_id) > 0
    assert wait_job(state, job_id, 60, harness) == "finished"
    after = state.tasks(job_id)
    for tid, started in done_before.items():
        assert after[tid]["started_at"] == started, f"{tid} ran again"
    # Windows of frames 6 and 7 stored before the failure are not rendered again.
    out = storage_root(harness) / "jobs" / job_id
    records = json.loads((out / "windows.json").read_text())["windows"]
    kept = [r for r in records if r["frame"] in (6, 7) and f"w{r['window']:04d}" in stored_before[r["frame"]]]
    assert kept and all(r["start"] < t_retry for r in kept)
    assert all(r["start"] > t_retry for r in records if r["frame"] == 8)
    assert_same_frames(out, reference(spec, tmp_path), range(12))


def test_a_broken_scene_fails_the_job_with_the_reason_and_stops(harness):
    (storage_root(harness) / "scenes").mkdir(parents=True)
    (storage_root(harness) / "scenes" / "broken.hvpack").write_bytes(b"this is not a scene pack" * 10)
    for _ in range(2):
        harness.start_worker()
    harness.wait_workers_alive()
    farm = harness.farm()
    job_id = farm.submit(JobSpec(scene="scenes/broken.hvpack", frames=(0, 3), width=64, height=64,
                                 window=32, chunk=4))
    state = farm.state
    assert wait_job(state, job_id, 60, harness) == "failed"
    reason = state.job(job_id)["reason"]
    assert "pack" in reason.lower(), reason
    attempts = sum(len(state.failures(job_id, tid)) for tid in state.tasks(job_id))
    assert attempts <= 4 * farm.settings.max_attempts
    time.sleep(2)  # and nothing keeps retrying
    assert attempts == sum(len(state.failures(job_id, tid)) for tid in state.tasks(job_id))
    assert not state.running(job_id)


def test_a_frame_that_cannot_be_stored_fails_the_job_with_the_reason(harness):
    # The render task that completes a frame stitches it; when that fails, the assembly is
    # counted and re-queued like any task, and a failure that repeats fails the job, once.
    farm = harness.farm()
    job_id = farm.submit(JobSpec(scene="office:1", frames=(0, 1), width=64, height=64, window=32,
                                 chunk=2))
    (storage_root(harness) / "jobs" / job_id / "frames").write_text("a file where a folder goes")
    for _ in range(2):
        harness.start_worker()
    state = farm.state
    assert wait_job(state, job_id, 90, harness) == "failed"
    reason = state.job(job_id)["reason"]
    assert reason.startswith("assemble task a000"), reason
    failures = [f for tid in state.tasks(job_id) if tid.startswith("a")
                for f in state.failures(job_id, tid)]
    assert 2 <= len(failures) <= farm.settings.max_attempts * 2
    assert all(not tid.startswith("r") or t["state"] == "done" for tid, t in state.tasks(job_id).items())
    assert not state.running(job_id)


def test_a_worker_that_keeps_failing_is_kept_off_the_job(harness, tmp_path):
    # w1's scene cache is unusable (a file where its folder should be): every task fails there.
    (tmp_path / "not-a-folder").write_text("")
    bad = harness.start_worker(HIVIZ_CACHE_DIR=str(tmp_path / "not-a-folder" / "cache"))
    harness.start_worker()
    harness.wait_workers_alive()
    farm = harness.farm()
    spec = JobSpec(scene="office:1", frames=(0, 7), width=64, height=64, window=32, chunk=2)
    job_id = farm.submit(spec)
    state = farm.state
    assert wait_job(state, job_id, 90, harness) == "finished"
    fails = state.worker_failures(job_id)
    limit = farm.settings.worker_failure_limit
    assert limit <= fails.get(bad.name, 0) <= limit + 1  # failed, then kept off
    assert "w2" not in fails
    records = json.loads((storage_root(harness) / "jobs" / job_id / "windows.json").read_text())["windows"]
    assert {r["worker"] for r in records} == {"w2"}
    assert_same_frames(storage_root(harness) / "jobs" / job_id, reference(spec, tmp_path), range(8))


def test_memory_cap_fails_the_task_with_the_reason_and_the_worker_keeps_serving(harness):
    """The cap holds where the submit's memory model (worker/planner.py) did not refuse: this
    job is planned before the 24 MiB worker is up, by the submitter's own 4096 MiB."""
    farm = harness.farm()
    big = farm.submit(JobSpec(scene="office:3", frames=(0, 0), width=256, height=256, window=256,
                              samples=64))
    worker = harness.start_worker(HIVIZ_TASK_MEMORY_MB="24")
    harness.wait_workers_alive()
    with pytest.raises(ValueError, match="over a work horse's memory limit of 24 MiB"):
        farm.submit(JobSpec(scene="office:3", frames=(0, 0), width=256, height=256, window=256, samples=64))
    state = farm.state
    assert wait_job(state, big, 60, harness) == "failed"
    assert "memory limit of 24 MiB exceeded" in state.job(big)["reason"]
    small = farm.submit(JobSpec(scene="office:1", frames=(0, 0), width=64, height=64, window=32))
    assert wait_job(state, small, 60, harness) == "finished", state.job(small)["reason"]
    assert worker.proc.poll() is None


def test_following_a_job_on_a_farm_without_workers_says_so(harness, capsys):
    """`hiviz render --farm` with no worker alive printed nothing and waited (found by the docs
    helper)."""
    from worker.client import follow

    farm = harness.farm()
    job_id = farm.submit(JobSpec(scene="office:1", frames=(0, 0), width=64, height=64, window=32))
    with pytest.raises(TimeoutError):
        follow(farm, job_id, progress=True, timeout=1)
    assert f"no worker of this farm is alive: job {job_id} waits" in capsys.readouterr().err


def test_wall_clock_cap_fails_the_task_with_the_reason_the_second_time(harness):
    """The limit is the worker's own HIVIZ_TASK_TIMEOUT; it was the submitter's (found by the
    docs helper): a worker's setting did nothing. Alone, the worker tries it once more."""
    harness.start_worker(HIVIZ_TASK_TIMEOUT="1")
    harness.wait_workers_alive()
    farm = harness.farm(task_timeout=3600)  # the submitter's setting does not apply
    # One task, far over the limit even as a retry that resumes from the frames stored before.
    job_id = farm.submit(JobSpec(**{**SLOW, "width": 256, "height": 256, "window": 256}, frames=(0, 47), chunk=48))
    assert wait_job(farm.state, job_id, 60, harness) == "failed"
    assert "wall-clock limit of 1 s exceeded" in farm.state.job(job_id)["reason"]
    (task_id,) = [t.id for t in farm.state.plan(job_id).tasks if t.id.startswith("r")]
    assert [f["reason"] for f in farm.state.failures(job_id, task_id)] == ["wall-clock limit of 1 s exceeded"] * 2


def test_a_hung_work_horse_is_killed_and_its_task_finished_by_another_worker(harness, tmp_path):
    """A horse stuck past the wall clock (here SIGSTOPped: a hung mount, a call into the core that
    never returns) failed its whole job, though another worker was idle (noted in session 14):
    the task now gets one more try, and the worker it hung on hands it on."""
    # The limit well after w2 is up: killed sooner, the horse's retry could find w1 alone.
    slow = harness.start_worker(HIVIZ_TASK_TIMEOUT="8")
    harness.wait_workers_alive()
    farm = harness.farm()
    spec = JobSpec(**{**SLOW, "width": 64, "height": 64}, frames=(0, 23), chunk=24)
    job_id = farm.submit(spec)
    state = farm.state
    wait_for(lambda: state.running(job_id) and slow.horse_pids(), 30, "the task running on w1", harness)
    os.kill(slow.horse_pids()[0], signal.SIGSTOP)
    harness.start_worker()
    harness.wait_workers_alive()
    assert wait_job(state, job_id, 90, harness) == "finished", state.job(job_id).get("reason")
    (task_id,) = [t.id for t in state.plan(job_id).tasks if t.id.startswith("r")]
    assert [(f["worker"], f["reason"]) for f in state.failures(job_id, task_id)] == [
        ("w1", "wall-clock limit of 8 s exceeded")]
    records = json.loads((storage_root(harness) / "jobs" / job_id / "windows.json").read_text())["windows"]
    assert "w2" in {r["worker"] for r in records}  # w1 kept the frames it stored before it hung
    assert_same_frames(storage_root(harness) / "jobs" / job_id, reference(spec, tmp_path), range(24))
    assert slow.proc.poll() is None  # and the worker it hung on still serves


def test_worker_refuses_a_redis_that_may_evict(redis_url, harness):
    conn = redis.Redis.from_url(redis_url)
    conn.config_set("maxmemory-policy", "allkeys-lru")
    try:
        with pytest.raises(RedisPolicyError, match="noeviction"):
            check_redis_policy(conn)
        worker = harness.start_worker()
        assert worker.proc.wait(30) == 2
        assert "noeviction" in worker.log.read_text()
    finally:
        conn.config_set("maxmemory-policy", "noeviction")


def test_worker_refuses_an_unusable_storage_or_an_unreachable_redis_in_one_line(redis_url, harness):
    """A worker with a bad storage URL started anyway: it heartbeat, failed every maintenance
    pass and kept winning the reconciler's turn, so a job whose tasks RQ had lost never came back
    (found by the reliability helper); an unreachable Redis was a traceback."""
    bad_storage = harness.start_worker(HIVIZ_STORAGE_URL="bogus:///tmp/nowhere")
    assert bad_storage.proc.wait(30) == 2
    text = bad_storage.log.read_text()
    assert "storage 'bogus:///tmp/nowhere' is not usable" in text and "Traceback" not in text, text
    assert redis.Redis.from_url(redis_url).get("hiviz:config:storage_url") is None  # not registered
    no_redis = subprocess.run([sys.executable, "-m", "worker.workerproc", "--url", "redis://:pw-s3cr3t@127.0.0.1:1/0"],
                              check=False, capture_output=True, text=True, timeout=60,
                              env={**harness.env, "HIVIZ_REDIS_START_WAIT": "1"})
    assert no_redis.returncode == 2 and "Traceback" not in no_redis.stderr, no_redis.stderr
    # Without its password (it was printed with it, found by the deployment helper).
    assert "Redis at redis://:***@127.0.0.1:1/0 is not reachable" in no_redis.stderr, no_redis.stderr
    assert "pw-s3cr3t" not in no_redis.stderr


def test_a_worker_started_before_redis_waits_for_it_and_then_serves(tmp_path, harness):
    """A worker whose Redis was not up yet exited at once: on Kubernetes, where the farm's pods
    start in any order, that was a restart loop with growing back-off on every first deploy
    (found by the deployment helper). It now waits up to HIVIZ_REDIS_START_WAIT seconds."""
    from worker.dispatch import Farm
    from worker.redis_server import RedisServer, free_port
    from worker.state import FarmState

    port = free_port()
    log = tmp_path / "early.log"
    proc = subprocess.Popen([sys.executable, "-m", "worker.workerproc", "--url", f"redis://127.0.0.1:{port}/0",
                             "--name", "early", "--burst"],
                            env=harness.env, stdout=log.open("w"), stderr=subprocess.STDOUT, start_new_session=True)
    try:
        wait_for(lambda: "waiting up to 60 s for Redis" in log.read_text(), 60, "the worker to wait")
        assert proc.poll() is None, log.read_text()
        server = RedisServer(tmp_path / "late-redis", port=port).start()
        try:
            state = FarmState(redis.Redis.from_url(server.url))
            spec = JobSpec(scene="office:1", frames=(0, 1), width=64, height=64, window=32)
            job_id = Farm(server.url, harness.settings(redis_url=server.url)).submit(spec)
            assert proc.wait(120) == 0, log.read_text()  # --burst: it served the job, then left
            assert state.job(job_id)["state"] == "finished", log.read_text()
        finally:
            server.stop()
    finally:
        if proc.poll() is None:
            proc.kill()


def test_an_idle_autoscaled_farm_cuts_auto_windows_for_the_workers_it_will_have(harness):
    """A job sent to a farm with one worker up was cut for that one worker (4 tasks a worker),
    so the workers an autoscaler then added had nothing to take: a 1920 x 1080 shot of 48
    frames made 6 tasks for a farm that scales to 32 (found by the deployment helper).
    HIVIZ_PLAN_WORKERS, the autoscaler's ceiling, is the least a job is cut for."""
    from worker.state import FarmState

    spec = JobSpec(scene="office:1", frames=(0, 47), width=1920, height=1080, chunk=8)
    alone = harness.farm().submit(spec)
    scaled = harness.farm(plan_workers=32).submit(spec)
    state = FarmState(redis.Redis.from_url(harness.redis_url))
    tasks = {job: len([t for t in state.tasks(job) if t.startswith("r")]) for job in (alone, scaled)}
    assert tasks[alone] < 32 <= 4 * 32 <= tasks[scaled], tasks
    for job in (alone, scaled):
        harness.farm().cancel(job)


def test_invalid_specs_are_refused_before_anything_is_queued(redis_url):
    from pydantic import ValidationError

    for bad in ({"window": 16}, {"frames": [9, 3]}, {"width": 0}, {"algorithm": "raycast"}):
        with pytest.raises(ValidationError):
            JobSpec.model_validate({"scene": "office:1", "frames": [0, 3], **bad})
    rq = redis.Redis.from_url(redis_url)
    assert not rq.keys("hiviz:job:*") and not rq.keys("rq:queue:*")


def test_a_scene_cameras_path_gives_the_workers_its_fps():
    """The farm's side of DESIGN.md's scene_camera defaults: the naming path's fps wins."""
    scene = load_scene_spec("office:1")
    spec = JobSpec(scene="office:1", width=48, height=32,
                   camera={"version": 1, "scene_camera": "walkthrough", "frames": [6, 6], "fps": 12})
    assert spec.frame_range() == (6, 6)
    at_24 = JobSpec(scene="office:1", width=48, height=32, frames=(12, 12),
                    camera={"version": 1, "scene_camera": "walkthrough"})
    assert camera_of(camera_path_of(spec, scene), 6, 48, 32) == camera_of(camera_path_of(at_24, scene), 12, 48, 32)


def test_a_worker_restarted_under_its_name_serves_and_a_second_of_that_name_is_refused(harness, tmp_path):
    """A worker killed and started again under the same --name (a service manager's restart)
    died with RQ's "There exists an active worker named ... already" for up to 8 minutes, RQ's
    record of the dead one (found by the reliability helper). Once the farm's lease on the name
    runs out the name is free; while it lives, a second worker of that name is refused."""
    from worker.state import FarmState

    first = harness.start_worker()  # named w1
    harness.wait_workers_alive()

    def another_w1(log_name: str) -> subprocess.Popen:
        return subprocess.Popen([sys.executable, "-m", "worker.workerproc", "--url", harness.redis_url, "--name", "w1"],
                                env=harness.env, stdout=(tmp_path / log_name).open("w"), stderr=subprocess.STDOUT,
                                start_new_session=True)

    twin = another_w1("twin.log")
    assert twin.wait(60) == 2
    assert "a live worker is named 'w1' already" in (tmp_path / "twin.log").read_text()
    first.proc.kill()
    first.proc.wait()
    again = another_w1("again.log")
    try:
        state = FarmState(redis.Redis.from_url(harness.redis_url))
        job_id = harness.farm().submit(JobSpec(scene="office:1", frames=(0, 1), width=64, height=64, window=32))
        assert wait_job(state, job_id, 120, harness) == "finished", (tmp_path / "again.log").read_text()[-2000:]
        assert again.poll() is None
    finally:
        again.terminate()
        again.wait(30)
