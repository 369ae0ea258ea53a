"""The job's server-sent events: every window and frame, in order, then the terminal state; a
client that reconnects with Last-Event-ID gets only what it missed."""

from __future__ import annotations

import threading

from api.client import HivizClient
from tests.api.conftest import SMALL_JOB


def _stream(client, job_id, headers=None):
    events = []
    with client.stream("GET", f"/v1/jobs/{job_id}/events", headers=headers or {},
                       timeout=60) as response:
        assert response.status_code == 200
        assert response.headers["content-type"].startswith("text/event-stream")
        from api.client import parse_sse

        events.extend(parse_sse(response.iter_lines()))
    return events


def _ordered(events):
    ids = [tuple(map(int, e.id.split("-"))) for e in events]
    return ids == sorted(ids) and len(set(ids)) == len(ids)


def test_live_events_arrive_in_order(tenant, workers):
    job = tenant.post("/v1/jobs", json=SMALL_JOB).json()
    got: list = []
    follower = threading.Thread(target=lambda: got.extend(_stream(tenant, job["id"])))
    follower.start()  # connects while the job runs
    follower.join(120)
    assert not follower.is_alive(), "the stream did not end with the job"
    assert _ordered(got)
    windows = [(e.data["frame"], e.data["window"]) for e in got if e.type == "window"]
    frames = [e.data["frame"] for e in got if e.type == "frame"]
    states = [e.data["state"] for e in got if e.type == "job"]
    assert sorted(windows) == sorted((f, w) for f in range(4) for w in ("w0000", "w0001",
                                                                         "w0002", "w0003"))
    assert sorted(frames) == [0, 1, 2, 3]
    assert states[0] == "queued" and states[-1] == "finished" and got[-1].type == "job"
    # Each frame is assembled only after all its windows are stored.
    position = {id(e): i for i, e in enumerate(got)}
    for f in range(4):
        last_window = max(position[id(e)] for e in got if e.type == "window" and e.data["frame"] == f)
        frame_event = next(position[id(e)] for e in got if e.type == "frame" and e.data["frame"] == f)
        assert last_window < frame_event
    assert all(e.data["ms"] > 0 and e.data["worker"] for e in got if e.type == "window")


def test_resume_with_last_event_id(finished_job):
    client, job = finished_job
    everything = _stream(client, job["id"])
    cut = everything[len(everything) // 2]
    rest = _stream(client, job["id"], headers={"Last-Event-ID": cut.id})
    assert [e.id for e in rest] == [e.id for e in everything[len(everything) // 2 + 1:]]
    bad = client.get(f"/v1/jobs/{job['id']}/events", headers={"Last-Event-ID": "nonsense"})
    assert bad.status_code == 422
    # Past Redis's 64-bit halves, XREAD failed inside a stream already answered 200.
    for ask in ({"headers": {"Last-Event-ID": "99999999999999999999-0"}},
                {"params": {"after": f"{2**64}-0"}}):
        too_far = client.get(f"/v1/jobs/{job['id']}/events", **ask)
        assert too_far.status_code == 422 and "2^64" in too_far.json()["detail"], ask


def test_client_wait_follows_to_the_end(api, tenant, workers):
    with HivizClient(api.url, token=tenant.token) as client:
        job = client.submit({**SMALL_JOB, "frames": [0, 1]})
        seen = []
        final = client.wait(job["id"], on_event=seen.append, timeout=120)
    assert final["state"] == "finished"
    assert sum(1 for e in seen if e.type == "window") == 8


def test_an_idle_stream_stays_open_and_ends_when_its_token_is_revoked(farm_env, tmp_path):
    """With the default 5 s wait on the event stream, every idle stream (a paused or queued job)
    died at 5 s with a Redis read timeout in the API (found by the dashboard helper); and a
    stream opened before `hiviz token revoke` went on streaming. An API of its own, on the
    default wait, and no workers: the job stays queued, so its stream is idle."""
    import time

    import httpx
    import redis

    from api.app.records import Records
    from tests.api.conftest import ApiServer

    env = {k: v for k, v in farm_env.items() if k != "HIVIZ_SSE_POLL_MS"}
    server = ApiServer(env, tmp_path / "api.log")
    records = Records(redis.Redis.from_url(farm_env["HIVIZ_REDIS_URL"], decode_responses=True))
    token = records.create_token("idle-stream")
    try:
        with httpx.Client(base_url=server.url, headers={"Authorization": f"Bearer {token}"}, timeout=60) as c:
            job = c.post("/v1/jobs", json={**SMALL_JOB, "priority": "low"}).json()
            assert c.post(f"/v1/jobs/{job['id']}/pause").status_code == 200
            opened = time.monotonic()
            revoked_at = None
            with c.stream("GET", f"/v1/jobs/{job['id']}/events", timeout=30) as response:
                assert response.status_code == 200
                for _ in response.iter_raw():
                    if revoked_at is None and time.monotonic() - opened > 7:
                        records.revoke_token(token)
                        revoked_at = time.monotonic()
                    if time.monotonic() - opened > 25:
                        break
            ended = time.monotonic()
        assert revoked_at is not None, "the stream ended before 7 s:\n" + server.logs()
        assert ended - revoked_at < 12  # within one wait after the revoke
        assert "TimeoutError" not in server.logs()
    finally:
        records.revoke_tokens("idle-stream")
        server.stop()


def test_a_busy_stream_ends_soon_after_its_token_is_revoked(make_tenant, workers, farm_env):
    """The revocation check ran only when the stream was idle: a rendering job's stream went on
    to the job's end (found by the reviewing helper)."""
    import time

    import redis

    from api.app.records import Records
    from api.client import parse_sse

    _, client = make_tenant("busy")
    job = client.post("/v1/jobs", json={"scene": "office:2", "width": 128, "height": 128, "window": 32,
                                        "frames": [0, 47], "chunk": 1, "algorithm": "tiling",
                                        "samples": 64}).json()
    records = Records(redis.Redis.from_url(farm_env["HIVIZ_REDIS_URL"], decode_responses=True))
    revoked_at = None
    with client.stream("GET", f"/v1/jobs/{job['id']}/events", timeout=60) as response:
        for event in parse_sse(response.iter_lines()):
            if revoked_at is None and event.type == "window":
                records.revoke_token(client.token)
                revoked_at = time.monotonic()
    assert revoked_at is not None and time.monotonic() - revoked_at < 8
    state = redis.Redis.from_url(farm_env["HIVIZ_REDIS_URL"], decode_responses=True).hget(
        f"hiviz:job:{job['id']}", "state")
    assert state in ("queued", "running"), "the job ended before the stream: the test proves nothing"
    from worker.dispatch import Farm

    Farm(farm_env["HIVIZ_REDIS_URL"]).cancel(job["id"])  # its token is gone: the farm's own cancel


def test_a_tenants_open_streams_are_capped_and_never_starve_other_requests(api, make_tenant, workers):
    """About a hundred streams of one tenant took every connection of the API's shared Redis
    pool: every other request, of every tenant, then failed with 503 "Too many connections"
    (found by the web security helper). A tenant's streams are capped (429 past it), and the
    streams have a pool of their own."""
    import contextlib

    import httpx

    from tests.api.conftest import MAX_STREAMS

    _, alice = make_tenant("streams")
    _, bob = make_tenant("bystander")
    job = alice.post("/v1/jobs", json={**SMALL_JOB, "frames": [0, 47], "chunk": 1}).json()["id"]
    alice.post(f"/v1/jobs/{job}/pause")
    headers = {"Authorization": f"Bearer {alice.token}"}
    with contextlib.ExitStack() as streams, httpx.Client(base_url=api.url, timeout=30) as c:
        for _ in range(MAX_STREAMS):
            r = streams.enter_context(c.stream("GET", f"/v1/jobs/{job}/events", headers=headers))
            assert r.status_code == 200
        refused = c.get(f"/v1/jobs/{job}/events", headers=headers, timeout=10)  # (a stream never ends)
        assert refused.status_code == 429 and refused.headers["Retry-After"] == "5", refused.text
        assert f"the limit is {MAX_STREAMS}" in refused.json()["detail"]
        assert bob.get("/v1/jobs").status_code == 200 and alice.get(f"/v1/jobs/{job}").status_code == 200
    # Closed streams give their places back (each notices its client gone within a poll).
    from tests.waiting import wait_for

    def opens() -> bool:
        with httpx.Client(base_url=api.url, timeout=30) as c, \
                c.stream("GET", f"/v1/jobs/{job}/events", headers=headers) as again:
            return again.status_code == 200
    wait_for(opens, 30, "a stream to open again", interval=0.5)
    alice.post(f"/v1/jobs/{job}/cancel")
