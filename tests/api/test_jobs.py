"""Jobs through the API with real workers: validation, idempotency, the in-flight limit, and
cancel / pause / resume / retry changing what the farm does."""

from __future__ import annotations

import shutil
import time
from pathlib import Path

from tests.api import bundles
from tests.api.conftest import MAX_INFLIGHT, SMALL_JOB, wait_for, wait_job

DATA = Path(__file__).parents[1] / "data" / "ingest"

LONG_JOB = {**SMALL_JOB, "frames": [0, 23], "chunk": 1}  # 96 render tasks of one window-frame


def test_invalid_spec_lists_every_error_with_its_path(tenant):
    response = tenant.post("/v1/jobs", json={
        "scene": "../../etc/passwd", "width": 0, "window": 16, "frames": [5, 2], "samples": 3,
        "camera": {"version": 1, "fps": 24, "frames": [0, 1], "keys": [{"time": "soon"}]},
        "colour": "red"})
    assert response.status_code == 422
    body = response.json()
    assert body["type"] == "/problems/validation-error"
    paths = {e["path"] for e in body["errors"]}
    assert {"body.scene", "body.width", "body.window", "body.frames", "body.samples",
            "body.colour", "body.camera"} <= paths, paths
    window = next(e for e in body["errors"] if e["path"] == "body.window")
    assert "under 32 pixels" in window["message"]
    assert "paths and URLs are not accepted" in next(
        e["message"] for e in body["errors"] if e["path"] == "body.scene")
    assert tenant.get("/v1/jobs").json()["total"] == 0  # nothing was queued


def test_built_in_scenes_are_bounded_and_the_tower_is_one_of_them(tenant):
    for scene, bound in (("office:65", "1 <= N <= 64"), ("office-flat:11", "1 <= N <= 10"),
                         ("tower:409", "1 <= N <= 408")):
        response = tenant.post("/v1/jobs", json={**SMALL_JOB, "scene": scene})
        assert response.status_code == 422, scene
        assert bound in response.json()["errors"][0]["message"]
    accepted = tenant.post("/v1/jobs", json={**SMALL_JOB, "scene": "tower:2"})
    assert accepted.status_code == 201
    assert tenant.post(f"/v1/jobs/{accepted.json()['id']}/cancel").status_code == 200


def test_a_job_of_more_tasks_than_the_limit_is_refused_counting_one_assembly_per_frame(tenant):
    """Few render tasks (one window, huge chunks) but 891,376 frames: each frame is a task of its
    own (its assembly). Counting render tasks alone let this in, and its submit timed out: a 500
    (found by the schema fuzzer)."""
    response = tenant.post("/v1/jobs", json={**SMALL_JOB, "frames": [431, 891806], "chunk": 6057})
    assert response.status_code == 422, response.text
    error = response.json()["errors"][0]
    assert error["path"] == "body.frames" and "one assembly per frame" in error["message"]
    assert tenant.get("/v1/jobs").json()["total"] == 0


def test_numbers_past_what_the_farm_can_hold_are_refused_at_submit(tenant):
    """Each was accepted, or was a 500: a frame number of 401 digits (float overflow in the
    task count), frame 2^63 (the frame's EXR write failed after every window rendered), key
    times x fps past a float (floor(inf)), a window of 10^400 pixels."""
    key = {"position": [0, 1.7, 5], "look_at": [0, 1.5, 0]}
    cases = {
        "body.frames": {**SMALL_JOB, "frames": [0, 10**400]},
        "body.window": {**SMALL_JOB, "window": 10**400},
        "body.camera": {**SMALL_JOB, "frames": None,
                        "camera": {"version": 1, "fps": 24,
                                   "keys": [{**key, "time": 0.0}, {**key, "time": 1e308}]}},
    }
    for path, body in cases.items():
        response = tenant.post("/v1/jobs", json=body)
        assert response.status_code == 422, (path, response.text)
        assert response.json()["errors"][0]["path"] == path, response.text
    last = tenant.post("/v1/jobs", json={**SMALL_JOB, "frames": [2**63, 2**63]})
    assert last.status_code == 422 and "go up to 10,000,000" in last.json()["detail"]
    assert tenant.get("/v1/jobs").json()["total"] == 0


def test_a_job_too_big_for_a_work_horses_memory_is_refused_at_submit(tenant, workers):
    """A 16384 x 16384 frame was accepted; its windows rendered (11 GB of parts) and then its
    assembly failed at the horses' 4096 MiB limit, on every retry (found by the adversarial
    helper). Frames and windows that cannot fit are refused now, by the limit the live workers
    report; auto windows are sized to fit."""
    big = tenant.post("/v1/jobs", json={**SMALL_JOB, "width": 16384, "height": 16384, "window": 2048,
                                        "frames": [0, 0]})
    assert big.status_code == 422, big.text
    error = big.json()["errors"][0]
    assert error["path"] == "body.width" and "to assemble" in error["message"] and "4,096 MiB" in error["message"]
    window = tenant.post("/v1/jobs", json={**SMALL_JOB, "width": 4096, "height": 4096, "window": 4096,
                                           "algorithm": "hzb", "samples": 64, "frames": [0, 0]})
    assert window.status_code == 422 and window.json()["errors"][0]["path"] == "body.window", window.text
    assert tenant.get("/v1/jobs").json()["total"] == 0
    auto = tenant.post("/v1/jobs", json={**SMALL_JOB, "width": 4096, "height": 4096, "window": "auto",
                                         "algorithm": "hzb", "samples": 64, "frames": [0, 0]})
    assert auto.status_code == 201, auto.text
    assert auto.json()["window_size"] < 2048  # 1,750 bytes a pixel at 64 samples: a 2048^2 window would not fit
    tenant.post(f"/v1/jobs/{auto.json()['id']}/cancel")


def test_unknown_scene_and_missing_scene_camera(tenant, workers):
    response = tenant.post("/v1/jobs", json={"scene": "0" * 32, "frames": [0, 0]})
    assert response.status_code == 422 and response.json()["errors"][0]["path"] == "body.scene"
    scene = tenant.post("/v1/scenes", content=bundles.cube_glb(size=2.25),
                        params={"filename": "cam.glb", "wait": 60},
                        headers={"Content-Type": "application/octet-stream"}).json()
    response = tenant.post("/v1/jobs", json={"scene": scene["id"], "frames": [0, 0],
                                             "camera": {"version": 1, "scene_camera": "Nope"}})
    assert response.status_code == 422
    assert response.json()["errors"][0]["path"] == "body.camera.scene_camera"
    assert "'Cam'" in response.json()["detail"]


def test_naming_a_skipped_scene_camera_says_why_it_was_skipped(tenant, workers):
    """Khronos' Cameras.gltf has a perspective camera0 and an orthographic camera1, which
    ingest skips with a warning: naming camera1 said only that there is no such camera."""
    folder = DATA / "gltf-khronos" / "Cameras"
    bundle = bundles.zip_of({name: (folder / name).read_bytes() for name in ("Cameras.gltf", "simpleSquare.bin")})
    scene = tenant.post("/v1/scenes", content=bundle, params={"filename": "Cameras.zip", "wait": 60},
                        headers={"Content-Type": "application/octet-stream"}).json()
    assert scene["state"] == "ready", scene
    response = tenant.post("/v1/jobs", json={"scene": scene["id"], "frames": [0, 0],
                                             "camera": {"version": 1, "scene_camera": "camera1"}})
    assert response.status_code == 422
    assert "orthographic cameras are not supported" in response.json()["detail"]


def test_a_scene_cameras_frames_come_from_the_scene_when_the_job_gives_none(tenant, workers):
    """DESIGN.md: with `scene_camera`, `frames` and `fps` default to the scene's animation. The
    spec was refused ("give frames") before the scene was looked at."""
    usd = Path(__file__).parents[1] / "data/ingest/openusd/testUsdAbcCamera/testShotFlattened.usd"
    scene = tenant.post("/v1/scenes", content=usd.read_bytes(), params={"filename": usd.name, "wait": 60},
                        headers={"Content-Type": "application/octet-stream"}).json()
    assert scene["summary"]["cameras"]["/World/main_cam"]["frames"] == [1, 20]
    small = {"width": 64, "height": 48, "window": 32, "chunk": 20}
    for camera in ({"version": 1, "scene_camera": "/World/main_cam"}, None):  # named, or the first
        job = tenant.post("/v1/jobs", json={"scene": scene["id"], "camera": camera, **small})
        assert job.status_code == 201, job.text
        assert job.json()["spec"]["frames"] == [1, 20]
        assert tenant.post(f"/v1/jobs/{job.json()['id']}/cancel").status_code == 200
    # A built-in scene's cameras too: office:N's first is the 48-frame walkthrough.
    job = tenant.post("/v1/jobs", json={"scene": "office:1", **small})
    assert job.status_code == 201 and job.json()["spec"]["frames"] == [0, 47]
    assert tenant.post(f"/v1/jobs/{job.json()['id']}/cancel").status_code == 200
    unknown = tenant.post("/v1/jobs", json={"scene": "office:1", "camera": {"version": 1, "scene_camera": "x"}})
    assert unknown.status_code == 422 and unknown.json()["errors"][0]["path"] == "body.camera.scene_camera"
    # A still scene camera gives its one frame.
    still = tenant.post("/v1/scenes", content=bundles.cube_glb(size=2.0), params={"filename": "still.glb", "wait": 60},
                        headers={"Content-Type": "application/octet-stream"}).json()
    job = tenant.post("/v1/jobs", json={"scene": still["id"], "camera": {"version": 1, "scene_camera": "Cam"}, **small})
    assert job.status_code == 201 and job.json()["spec"]["frames"] == [0, 0]
    assert tenant.post(f"/v1/jobs/{job.json()['id']}/cancel").status_code == 200


def test_tiling_samples_and_the_filters_two_names_are_settled_at_submit(tenant):
    """tiling at 4 or 16 samples was accepted and failed at render; `cosine`, the name `hiviz
    render` and the issue use, was refused by the API, which called it `cosine-hump` only."""
    for samples in (4, 16):
        response = tenant.post("/v1/jobs", json={**SMALL_JOB, "algorithm": "tiling", "samples": samples})
        assert response.status_code == 422, response.text
        assert "tiling renders 1 (point sampled) or 64" in response.json()["detail"]
        assert response.json()["errors"][0]["path"] == "body.samples"
    assert tenant.get("/v1/jobs").json()["total"] == 0
    job = tenant.post("/v1/jobs", json={**SMALL_JOB, "algorithm": "tiling", "samples": 64, "filter": "cosine"})
    assert job.status_code == 201 and job.json()["spec"]["filter"] == "cosine-hump"
    assert tenant.post(f"/v1/jobs/{job.json()['id']}/cancel").status_code == 200


def test_idempotent_submit(tenant, workers):
    key = {"Idempotency-Key": "render-shot-42"}
    first = tenant.post("/v1/jobs", json=SMALL_JOB, headers=key)
    assert first.status_code == 201
    again = tenant.post("/v1/jobs", json=SMALL_JOB, headers=key)
    assert again.status_code == 200 and again.json()["id"] == first.json()["id"]
    other = tenant.post("/v1/jobs", json={**SMALL_JOB, "frames": [0, 1]}, headers=key)
    assert other.status_code == 409
    assert other.json()["type"] == "/problems/idempotency-key-reused"
    assert tenant.get("/v1/jobs").json()["total"] == 1
    wait_job(tenant, first.json()["id"])


def test_in_flight_limit_answers_429_with_retry_after(tenant):
    # Paused at once so nothing finishes while the limit is tested.
    ids = []
    for _ in range(MAX_INFLIGHT):
        job = tenant.post("/v1/jobs", json=LONG_JOB).json()
        tenant.post(f"/v1/jobs/{job['id']}/pause")
        ids.append(job["id"])
    response = tenant.post("/v1/jobs", json=SMALL_JOB)
    assert response.status_code == 429
    assert response.json()["type"] == "/problems/too-many-jobs"
    assert 1 <= int(response.headers["retry-after"]) <= 300
    tenant.post(f"/v1/jobs/{ids[0]}/cancel")
    assert tenant.post("/v1/jobs", json=SMALL_JOB).status_code == 201  # a place is free again
    for job_id in ids[1:]:
        tenant.post(f"/v1/jobs/{job_id}/cancel")


def test_get_job_progress_and_eta(tenant, workers):
    job = tenant.post("/v1/jobs", json=LONG_JOB).json()
    assert job["progress"]["windows_total"] == 4 * 24 and job["windows_per_frame"] == 4
    assert len(job["progress"]["frames"]) == 24
    seen = wait_for(lambda: (j := tenant.get(f"/v1/jobs/{job['id']}").json())
                    ["progress"]["windows_done"] >= 4 and j, 60, "first windows")
    if seen["state"] == "running":
        assert seen["window_ms_mean"] > 0 and seen["eta_seconds"] is not None
    final = wait_job(tenant, job["id"])
    assert final["state"] == "finished"
    assert final["progress"]["windows_done"] == 96 and final["progress"]["fraction"] == 1.0
    assert all(f["assembled"] for f in final["progress"]["frames"])
    assert final["eta_seconds"] is None and final["finished_at"] >= final["created_at"]
    listed = tenant.get("/v1/jobs", params={"state": "finished"}).json()
    assert [j["id"] for j in listed["jobs"]] == [job["id"]]
    assert tenant.get("/v1/jobs", params={"state": "running"}).json()["jobs"] == []


def test_pause_stops_work_and_resume_finishes(tenant, workers):
    job = tenant.post("/v1/jobs", json=LONG_JOB).json()
    url = f"/v1/jobs/{job['id']}"
    wait_for(lambda: tenant.get(url).json()["progress"]["windows_done"] > 0, 60, "a window")
    paused = tenant.post(f"{url}/pause").json()
    assert paused == {"id": job["id"], "state": "paused", "changed": True, "tasks_enqueued": 0}
    time.sleep(1.5)  # tasks under way stop at their next frame boundary
    held = tenant.get(url).json()["progress"]["windows_done"]
    time.sleep(2.0)
    assert tenant.get(url).json()["progress"]["windows_done"] == held
    assert held < 96
    assert tenant.post(f"{url}/pause").json()["changed"] is False  # already paused
    resumed = tenant.post(f"{url}/resume").json()
    assert resumed["state"] == "running" and resumed["tasks_enqueued"] > 0
    assert wait_job(tenant, job["id"])["state"] == "finished"
    conflict = tenant.post(f"{url}/resume")
    assert conflict.status_code == 409 and conflict.json()["type"] == "/problems/conflict"


def test_cancel_stops_the_job(tenant, workers):
    job = tenant.post("/v1/jobs", json=LONG_JOB).json()
    url = f"/v1/jobs/{job['id']}"
    wait_for(lambda: tenant.get(url).json()["progress"]["windows_done"] > 0, 60, "a window")
    out = tenant.post(f"{url}/cancel").json()
    assert out["state"] == "cancelled" and out["changed"] is True
    time.sleep(1.5)
    done = tenant.get(url).json()["progress"]["windows_done"]
    time.sleep(2.0)
    assert tenant.get(url).json()["progress"]["windows_done"] == done < 96
    assert tenant.get(url).json()["state"] == "cancelled"
    # The list's progress is the job's own (it was frames assembled, the page's windows done).
    listed = next(j for j in tenant.get("/v1/jobs").json()["jobs"] if j["id"] == job["id"])
    assert listed["fraction"] == tenant.get(url).json()["progress"]["fraction"] == done / 96
    assert tenant.post(f"{url}/cancel").json()["changed"] is False
    assert tenant.post(f"{url}/retry").status_code == 409
    assert tenant.delete(url).status_code == 204
    assert tenant.get(url).status_code == 404


def test_retry_runs_failed_windows_again(tenant, workers, storage_root, blob_of):
    scene = tenant.post("/v1/scenes", content=bundles.cube_glb(size=2.5),
                        params={"filename": "flaky.glb", "wait": 60},
                        headers={"Content-Type": "application/octet-stream"}).json()
    pack = storage_root / "scenes" / f"{blob_of(scene)}.hvpack"
    hidden = pack.with_suffix(".away")
    shutil.move(pack, hidden)  # storage loses the pack: every render task fails
    job = tenant.post("/v1/jobs", json={"scene": scene["id"], "width": 64, "height": 64,
                                        "window": 32, "frames": [0, 1]}).json()
    failed = wait_job(tenant, job["id"], timeout=90)
    assert failed["state"] == "failed" and "FileNotFoundError" in failed["reason"], failed
    shutil.move(hidden, pack)
    out = tenant.post(f"/v1/jobs/{job['id']}/retry").json()
    assert out["state"] == "running" and out["tasks_enqueued"] > 0
    final = wait_job(tenant, job["id"])
    assert final["state"] == "finished", final
    assert final["progress"]["windows_done"] == 8


def test_a_json_body_over_the_limit_is_a_problem_not_plain_text(tenant):
    """Starlette's body limit answered 413 as text/plain "Content Too Large", before any of the
    API's handlers: every other error is application/problem+json."""
    body = b'{"scene": "office:1", "pad": "' + b"x" * (5 << 20) + b'"}'
    response = tenant.post("/v1/jobs", content=body, headers={"Content-Type": "application/json"})
    assert response.status_code == 413
    assert response.headers["content-type"].startswith("application/problem+json")
    problem = response.json()
    assert problem["type"].endswith("/problems/payload-too-large") and "HIVIZ_MAX_JSON_BYTES" in problem["detail"]
    assert tenant.get("/v1/jobs").json()["total"] == 0


def test_a_job_whose_record_cannot_be_written_is_not_queued(redis_server, tmp_path, monkeypatch):
    """A submit queued the job on the farm, then wrote the tenant's record of it: when that
    write failed (Redis refusing writes), the client got a 500 and the farm rendered a job that
    no tenant's list showed. The record now comes first. A database of its own keeps the
    session's workers off this job."""
    import pytest
    import redis

    from api.app.context import Context
    from api.app.jobs import submit_spec
    from api.app.settings import ApiSettings
    from worker.spec import JobSpec

    ctx = Context(ApiSettings(redis_url=redis_server.url.rsplit("/", 1)[0] + "/5",
                              storage_url=(tmp_path / "storage").as_uri()))
    ctx.r.flushdb()
    spec = JobSpec.model_validate(SMALL_JOB)

    def refused(*args, **kwargs):
        raise redis.ResponseError("READONLY You can't write against a read only replica.")

    monkeypatch.setattr(ctx.records, "add_job", refused)
    with pytest.raises(redis.ResponseError):
        submit_spec(ctx, "t", spec, "office:1", "a" * 32)
    assert ctx.state.job("a" * 32) is None
    assert not [k for k in ctx.r.keys("rq:job:*")], "tasks were queued"
    assert ctx.records.inflight("t") == []  # its place in the tenant's jobs in flight given back
    monkeypatch.undo()
    submit_spec(ctx, "t", spec, "office:1", "b" * 32)  # the same farm, writable again
    assert ctx.state.job("b" * 32) is not None and ctx.records.job_ids("t") == ["b" * 32]
