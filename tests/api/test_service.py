"""Health, readiness, metrics and workers; the CLI (`hiviz submit --wait --download`, status,
jobs, cancel, download) against the live API; the single-user mode; import boundaries."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from contextlib import contextmanager
from pathlib import Path

import httpx
import pytest

from tests.api.conftest import SMALL_JOB, wait_job


def test_health_and_readiness(api):
    assert httpx.get(api.url + "/healthz").json() == {"status": "ok", "checks": {}}
    ready = httpx.get(api.url + "/readyz")
    assert ready.status_code == 200
    assert ready.json()["checks"] == {"redis": "ok", "storage": "ok"}


def test_readiness_says_when_redis_is_gone(farm_env, tmp_path):
    import asyncio

    from api.app import create_app
    from api.app.settings import ApiSettings

    app = create_app(ApiSettings(redis_url="redis://127.0.0.1:1/0",
                                 storage_url=(tmp_path / "s").as_uri()))

    async def probe():
        transport = httpx.ASGITransport(app=app)
        async with httpx.AsyncClient(transport=transport, base_url="http://t") as c:
            return await c.get("/readyz")

    response = asyncio.run(probe())
    assert response.status_code == 503
    assert response.json()["checks"]["redis"].startswith("unreachable")


def test_metrics_count_the_farm(tenant, workers, api):
    job = tenant.post("/v1/jobs", json=SMALL_JOB).json()
    wait_job(tenant, job["id"])
    text = httpx.get(api.url + "/metrics").text
    values = {}
    for line in text.splitlines():
        if line and not line.startswith("#"):
            name, value = line.rsplit(" ", 1)
            values[name] = float(value)
    assert values["hiviz_windows_rendered_total"] >= 16
    assert values["hiviz_frames_assembled_total"] >= 4
    assert values["hiviz_window_render_seconds_count"] == values["hiviz_windows_rendered_total"]
    assert values["hiviz_workers_live"] == 2
    for queue in ("hiviz-high", "hiviz-normal", "hiviz-low"):
        assert f'hiviz_queue_depth{{queue="{queue}"}}' in values
    # The autoscaling gauge (deploy/k8s KEDA trigger) is queued plus running over all queues.
    assert values["hiviz_tasks_outstanding"] == sum(
        values[f'hiviz_queue_depth{{queue="{q}"}}'] + values[f'hiviz_tasks_running{{queue="{q}"}}']
        for q in ("hiviz-high", "hiviz-normal", "hiviz-low"))
    assert values["hiviz_windows_per_second"] > 0
    again = httpx.get(api.url + "/metrics").text  # a second scrape counts nothing twice
    assert f"hiviz_windows_rendered_total {values['hiviz_windows_rendered_total']}" in again


def test_workers_list(tenant, workers):
    listed = tenant.get("/v1/workers").json()["workers"]
    assert sorted(w["name"] for w in listed) == ["apitest-w1", "apitest-w2"]
    for w in listed:
        assert w["heartbeat_age_s"] < 5 and w["pid"] > 0
        assert w["load"] is not None and 0 <= w["load"] <= 1


def _hiviz(env, *args, timeout=180):
    return subprocess.run([sys.executable, "-c", "from api.cli import main; main()", *args],
                          env=env, capture_output=True, text=True, timeout=timeout, check=False)


def test_cli_submit_wait_download(api, tenant, workers, farm_env, tmp_path):
    env = {**farm_env, "HIVIZ_API_URL": api.url, "HIVIZ_TOKEN": tenant.token}
    out = tmp_path / "out"
    run = _hiviz(env, "submit", "office:1", "--size", "64x64", "--window", "32", "--frames",
                 "0-1", "--wait", "--download", str(out))
    assert run.returncode == 0, run.stderr
    job_id = run.stdout.strip().splitlines()[-1]
    assert len(job_id) == 32
    assert (out / "frames" / "0001.png").exists() and (out / "windows.json").exists()
    status = _hiviz(env, "status", job_id)
    assert status.returncode == 0 and "finished" in status.stdout and "8/8 windows" in status.stdout
    listing = _hiviz(env, "jobs")
    assert job_id in listing.stdout
    again = tmp_path / "again"
    assert _hiviz(env, "download", job_id, str(again)).returncode == 0
    assert (again / "frames" / "0000.exr").read_bytes() == (out / "frames" / "0000.exr").read_bytes()
    bad = _hiviz(env, "submit", "office:1", "--size", "64x64", "--window", "8", "--frames", "0")
    assert bad.returncode == 2 and "body.window" in bad.stderr
    long_job = _hiviz(env, "submit", "office:1", "--size", "64x64", "--window", "32", "--frames",
                      "0-40", "--chunk", "1")
    cancelled = _hiviz(env, "cancel", long_job.stdout.strip().splitlines()[-1])
    assert cancelled.returncode == 0 and "cancelled" in cancelled.stdout


def test_cli_uploads_a_bundle(api, tenant, workers, farm_env, tmp_path):
    from tests.api import bundles

    bundle = tmp_path / "shot.glb"
    bundle.write_bytes(bundles.cube_glb(size=4.0))
    env = {**farm_env, "HIVIZ_API_URL": api.url, "HIVIZ_TOKEN": tenant.token}
    run = _hiviz(env, "submit", str(bundle), "--size", "64x64", "--window", "32", "--frames",
                 "0", "--wait")
    assert run.returncode == 0, run.stderr
    assert "12 triangles" in run.stderr and "Cam" in run.stderr
    scenes = tenant.get("/v1/scenes").json()["scenes"]
    assert [s["filename"] for s in scenes] == ["shot.glb"]


def test_cli_uploads_a_scene_file_with_the_files_it_references(api, tenant, workers, farm_env, tmp_path):
    """`hiviz submit Cameras.gltf` uploaded the .gltf alone, which the server refused for its
    missing simpleSquare.bin; and a .pack was sent as a scene id (found by the docs helper)."""
    import shutil

    source = Path(__file__).parents[1] / "data" / "ingest" / "gltf-khronos" / "Cameras"
    shutil.copytree(source, tmp_path / "Cameras")
    env = {**farm_env, "HIVIZ_API_URL": api.url, "HIVIZ_TOKEN": tenant.token}
    run = _hiviz(env, "submit", str(tmp_path / "Cameras" / "Cameras.gltf"), "--size", "64x64",
                 "--window", "32", "--frames", "0", "--wait")
    assert run.returncode == 0, run.stderr
    assert "the 1 file(s) it references, as Cameras.zip" in run.stderr and "2 triangles" in run.stderr
    outside = tmp_path / "lib"
    outside.mkdir()
    (tmp_path / "Cameras" / "simpleSquare.bin").rename(outside / "simpleSquare.bin")
    gltf = tmp_path / "Cameras" / "Cameras.gltf"
    gltf.write_text(gltf.read_text().replace('"simpleSquare.bin"', '"../lib/simpleSquare.bin"'))
    refused = _hiviz(env, "submit", str(gltf), "--frames", "0")
    assert refused.returncode == 2 and "outside its folder" in refused.stderr
    (tmp_path / "s.pack").write_bytes(b"HIVIZPK\x00")
    pack = _hiviz(env, "submit", str(tmp_path / "s.pack"), "--frames", "0")
    assert pack.returncode == 2 and "hiviz render SCENE --farm" in " ".join(pack.stderr.split())


def test_a_farm_render_from_the_cli_is_listed_for_its_tenant(api, make_tenant, workers, farm_env, tmp_path):
    """`hiviz render --farm` queued its job beside the API's records, so no tenant's dashboard
    or API listed it. With --tenant it is that tenant's job: listed, and its page and results
    served to its tokens, not another tenant's."""
    name, client = make_tenant("cli")
    run = _hiviz(farm_env, *_farm_render_args(farm_env), "--tenant", name, "-o", str(tmp_path / "out"))
    assert run.returncode == 0, run.stderr
    listed = client.get("/v1/jobs").json()["jobs"]
    assert len(listed) == 1 and listed[0]["state"] == "finished", listed
    job_id = listed[0]["id"]
    assert f"job {job_id}: on the dashboard of tenant {name!r}" in " ".join((run.stdout + run.stderr).split())
    page = client.get(f"/jobs/{job_id}", headers={"Cookie": f"hiviz_token={client.token}"})
    assert page.status_code == 200 and job_id[:12] in page.text
    assert job_id in client.get("/", headers={"Cookie": f"hiviz_token={client.token}"}).text
    assert client.get(f"/v1/jobs/{job_id}/frames/0000.exr").status_code == 200
    _, other = make_tenant("other")
    assert other.get(f"/v1/jobs/{job_id}").status_code == 404


def _farm_render_args(env) -> tuple[str, ...]:
    return ("render", "office:1", "--frames", "0-1", "--size", "64x64", "--window", "32",
            "--farm", env["HIVIZ_REDIS_URL"])


def test_a_cli_farm_render_for_a_tenant_keeps_the_apis_limits(api, make_tenant, workers, farm_env, tmp_path):
    """A tenant's job from the CLI is refused as the API refuses it, and before anything is
    queued: a tenant no token acts for (never made, or revoked), one at its limit of jobs in
    flight, a job over the task limit; --tenant needs --farm."""
    import redis

    from api.app.records import Records
    from worker.state import PREFIX

    r = redis.Redis.from_url(farm_env["HIVIZ_REDIS_URL"], decode_responses=True)

    def farm_jobs() -> set[str]:
        return {k for k in r.scan_iter(f"{PREFIX}:job:*") if k.count(":") == PREFIX.count(":") + 2}

    name, client = make_tenant("limits")
    revoked, _ = make_tenant("revoked")
    Records(r).revoke_tokens(revoked)
    held = client.post("/v1/jobs", json={**SMALL_JOB, "frames": [0, 47], "chunk": 1}).json()["id"]
    assert client.post(f"/v1/jobs/{held}/pause").json()["state"] == "paused"  # in flight
    before = farm_jobs()
    cases = [
        ({}, "nobody-here", "no token acts for tenant 'nobody-here'"),
        ({}, revoked, f"no token acts for tenant {revoked!r}"),
        ({"HIVIZ_TENANT_MAX_INFLIGHT": "1"}, name, f"1 jobs of tenant {name!r} are in flight; the limit is 1"),
        ({"HIVIZ_MAX_TASKS_PER_JOB": "5"}, name, "the limit is 5"),
    ]
    for extra, tenant, says in cases:
        run = _hiviz({**farm_env, **extra}, *_farm_render_args(farm_env), "--tenant", tenant,
                     "-o", str(tmp_path / "no"))
        assert run.returncode in (1, 2) and says in " ".join(run.stderr.split()), (tenant, run.stderr)
        assert not (tmp_path / "no").exists()
    assert farm_jobs() == before
    assert [j["id"] for j in client.get("/v1/jobs").json()["jobs"]] == [held]
    client.post(f"/v1/jobs/{held}/cancel")
    local = _hiviz({k: v for k, v in farm_env.items() if k != "HIVIZ_REDIS_URL"}, "render", "office:1",
                   "--tenant", name, "-o", str(tmp_path / "local"))
    assert local.returncode == 2 and "give --farm too" in local.stderr


def test_no_auth_mode(tmp_path, redis_server):
    import asyncio

    from api.app import create_app
    from api.app.settings import ApiSettings

    with pytest.raises(ValueError, match="127.0.0.1 only"):
        ApiSettings(no_auth=True, host="0.0.0.0")
    # From the command line: the reason in one line, not pydantic's dump of every setting's input
    # (a Redis URL's password among them).
    env = {**os.environ, "HIVIZ_REDIS_URL": "redis://:s3cret@127.0.0.1:1/0"}
    run = subprocess.run([sys.executable, "-c", "from api.cli import main; main()", "serve", "--no-auth",
                          "--host", "0.0.0.0"], env=env, check=False, capture_output=True, text=True, timeout=60)
    assert run.returncode == 2 and "127.0.0.1 only" in run.stderr
    assert "s3cret" not in run.stderr and "input_value" not in run.stderr
    app = create_app(ApiSettings(no_auth=True, redis_url=redis_server.url,
                                 storage_url=(tmp_path / "s").as_uri()))

    async def probe(base="http://127.0.0.1:8000", **headers):
        transport = httpx.ASGITransport(app=app)
        async with httpx.AsyncClient(transport=transport, base_url=base, headers=headers) as c:
            return await c.get("/v1/jobs"), await c.get("/"), await c.post("/v1/jobs/0/cancel")

    jobs, page, _ = asyncio.run(probe())
    assert jobs.status_code == 200
    assert page.status_code == 200 and "Single-user mode: no authentication" in page.text
    # Found by the web security helper: the check read HIVIZ_HOST, not the address the server
    # was reached on (the image binds 0.0.0.0); any Host was answered (DNS rebinding); any web
    # page could cancel jobs (the single user's browser sends no token to refuse).
    for base, headers, says in [
            ("http://192.0.2.2:8000", {}, "loopback only"),
            ("http://127.0.0.1:8000", {"Host": "rebind.attacker.example"}, "loopback host names"),
    ]:
        for response in asyncio.run(probe(base, **headers)):
            assert response.status_code == 403 and says in response.json()["detail"], (base, response.text)
    *_, cancel = asyncio.run(probe(Origin="http://localhost:8490"))
    assert cancel.status_code == 403 and "another origin" in cancel.json()["detail"]
    *_, cancel = asyncio.run(probe(**{"Sec-Fetch-Site": "cross-site"}))
    assert cancel.status_code == 403
    *_, cancel = asyncio.run(probe(Origin="http://127.0.0.1:8000"))
    assert cancel.status_code == 404  # same origin: on to the route (no job 0)


def test_api_imports_without_the_compiled_core():
    code = ("import sys; import api.app; app = api.app.create_app; from api.app import main; import worker.report.figures; "
            "import api.client, api.cli.service, api.tasks; "
            "assert 'renderer._core' not in sys.modules, 'the API loaded the core'; print('ok')")
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=60, check=False, cwd=Path(__file__).resolve().parents[2])
    assert run.returncode == 0 and run.stdout.strip() == "ok", run.stderr


def test_client_commands_say_in_one_line_that_the_api_is_down(tmp_path):
    """They printed a 250-line traceback (found by the docs helper)."""
    from worker.redis_server import free_port

    env = {**os.environ, "HIVIZ_API_URL": f"http://127.0.0.1:{free_port()}", "HIVIZ_TOKEN": "hvz_x"}
    for args in (["jobs"], ["status", "j1"], ["cancel", "j1"], ["download", "j1", str(tmp_path / "o")],
                 ["submit", "office:1", "--frames", "0", "--size", "64x64"]):
        run = subprocess.run([sys.executable, "-c", "from api.cli import main; main()", *args], env=env,
                             check=False, capture_output=True, text=True, timeout=60)
        assert run.returncode == 1, (args, run.stderr)
        assert "cannot reach the API" in run.stderr and "Traceback" not in run.stderr, (args, run.stderr)


def test_a_silent_worker_is_shown_as_such(tenant, workers, farm_env):
    """A worker killed with -9 stayed 'busy' on the workers page until its lease ran out."""
    import json
    import time

    import redis

    from worker.state import FarmState

    state = FarmState(redis.Redis.from_url(farm_env["HIVIZ_REDIS_URL"]))
    # Its last heartbeat 30 s ago, its lease (the key's lifetime) not yet run out.
    state.r.set("hiviz:worker:ghost", json.dumps({"host": "h", "pid": 1, "at": time.time() - 30}), ex=20)
    state.r.zadd("hiviz:workers", {"ghost": time.time() - 30})
    try:
        listed = {w["name"]: w for w in tenant.get("/v1/workers").json()["workers"]}
        assert listed["ghost"]["silent"] is True
        assert listed["apitest-w1"]["silent"] is False
    finally:
        state.worker_gone("ghost")


@contextmanager
def hiviz_serve(env: dict[str, str], log: Path | None = None, port: int | None = None):
    """`hiviz serve` in a process of its own, answering on the port it yields."""
    import signal

    from tests.waiting import wait_for
    from worker.redis_server import free_port

    port = port or free_port()
    out = log.open("w") if log else subprocess.DEVNULL
    proc = subprocess.Popen([sys.executable, "-c", "from api.cli import main; main()", "serve", "--port", str(port)],
                            env=env, stdout=out, stderr=subprocess.STDOUT, start_new_session=True)
    try:
        def up():
            try:
                return httpx.get(f"http://127.0.0.1:{port}/healthz", timeout=1).status_code == 200
            except httpx.HTTPError:
                return False
        wait_for(up, 60, "hiviz serve to answer")
        yield port
    finally:
        os.killpg(proc.pid, signal.SIGTERM)
        proc.wait(30)


def test_hiviz_serve_caps_a_requests_head_and_hides_the_redis_password(redis_server, tmp_path):
    """`hiviz serve` ran uvicorn's httptools parser, which took 256 MiB of headers without a
    token (the process grew by as much), and printed the Redis URL with its password (found by
    the web security helper)."""
    import socket

    url = redis_server.url.replace("redis://", "redis://:s3cr3t-pass@")
    env = {**os.environ, "HIVIZ_REDIS_URL": url, "HIVIZ_STORAGE_URL": (tmp_path / "s").as_uri()}
    log = tmp_path / "serve.log"
    with hiviz_serve(env, log) as port:
        with socket.create_connection(("127.0.0.1", port), timeout=10) as s:
            s.sendall(b"GET /healthz HTTP/1.1\r\nHost: 127.0.0.1\r\n")
            pad = b"X-Pad: " + b"a" * 8000 + b"\r\n"
            try:
                for _ in range(128):  # 1 MiB of headers
                    s.sendall(pad)
                s.sendall(b"\r\n")
                answer = s.recv(200)
            except (BrokenPipeError, ConnectionResetError):
                answer = b""
        assert not answer.startswith(b"HTTP/1.1 200"), answer
        assert httpx.get(f"http://127.0.0.1:{port}/healthz", timeout=5).status_code == 200
    text = log.read_text()
    assert "Redis redis://:***@" in text and "s3cr3t-pass" not in text, text[:500]


def test_hiviz_serve_closes_connections_that_send_no_whole_request_head_in_time(redis_server, tmp_path):
    """uvicorn has no timeout for a request's head: a connection that sent nothing, or a header
    byte every few seconds (slowloris), was held for ever, and enough of them use up the server's
    file descriptors. Requests that send their head in time are served, on a kept-alive
    connection too."""
    import socket

    env = {**os.environ, "HIVIZ_REDIS_URL": redis_server.url, "HIVIZ_STORAGE_URL": (tmp_path / "s").as_uri(),
           "HIVIZ_REQUEST_HEAD_TIMEOUT": "1.5"}

    def closed_by_server(s: socket.socket) -> bool:
        """Whether the server closes `s` (reads give EOF) within 20 s: far above the 1.5 s allowed."""
        s.settimeout(20)
        try:
            return s.recv(100) == b""
        except TimeoutError:
            return False
        except ConnectionResetError:
            return True

    with hiviz_serve(env) as port:
        with socket.create_connection(("127.0.0.1", port)) as idle:
            assert closed_by_server(idle), "a connection that sent nothing was kept"
        with socket.create_connection(("127.0.0.1", port)) as slow:
            slow.sendall(b"GET /healthz HTTP/1.1\r\nHost: 127.0.0.1\r\n")
            started = time.monotonic()
            try:
                while time.monotonic() - started < 4:  # a header byte every 0.2 s, never the end
                    slow.sendall(b"X")
                    time.sleep(0.2)
            except (BrokenPipeError, ConnectionResetError):
                pass
            assert closed_by_server(slow), "a head sent a byte at a time was waited for past its deadline"
        with socket.create_connection(("127.0.0.1", port), timeout=10) as kept:
            for _ in range(2):  # slow but in time, twice on one kept-alive connection
                for part in (b"GET /healthz HTTP/1.1\r\n", b"Host: 127.0.0.1\r\n", b"\r\n"):
                    kept.sendall(part)
                    time.sleep(0.3)
                answer = b""
                while b"\r\n\r\n" not in answer:
                    answer += kept.recv(4096)
                head, _, body = answer.partition(b"\r\n\r\n")
                assert head.startswith(b"HTTP/1.1 200"), answer
                length = int(next(line.split(b":")[1] for line in head.split(b"\r\n")
                                  if line.lower().startswith(b"content-length:")))
                while len(body) < length:
                    body += kept.recv(4096)
        assert httpx.get(f"http://127.0.0.1:{port}/healthz", timeout=5).status_code == 200


def test_following_a_job_rides_out_the_api_restarting(redis_server, tmp_path):
    """`hiviz submit --wait` gave up with "cannot reach the API" when the API restarted (or its
    Redis did) while it followed the job, which went on without it (found by the reliability
    helper). Following now waits for the API to come back; a one-off command still fails at
    once."""
    import threading

    from api.client import OUTAGE_S, HivizClient
    from worker.redis_server import free_port

    port = free_port()
    env = {**os.environ, "HIVIZ_REDIS_URL": redis_server.url, "HIVIZ_STORAGE_URL": (tmp_path / "s").as_uri()}
    token = subprocess.run([sys.executable, "-c", "from api.cli import main; main()", "token", "create",
                            "--tenant", "restarts"], env=env, check=True, capture_output=True,
                           text=True).stdout.strip().splitlines()[-1]
    client = HivizClient(f"http://127.0.0.1:{port}", token)
    with hiviz_serve(env, port=port):
        job_id = client.submit(SMALL_JOB)["id"]
        client.cancel(job_id)  # it ends without a worker
    started = time.monotonic()
    with pytest.raises(httpx.ConnectError):
        client.job(job_id)
    assert time.monotonic() - started < OUTAGE_S / 4
    followed: dict = {}

    def follow():
        try:
            followed["events"] = [e.type for e in client.events(job_id)]
            followed["job"] = client.job(job_id, patient=True)
        except Exception as exc:  # noqa: BLE001 (reported by the assertion below)
            followed["error"] = repr(exc)

    follower = threading.Thread(target=follow, daemon=True)
    follower.start()
    time.sleep(2)  # it finds no API for a while
    assert follower.is_alive() and not followed
    with hiviz_serve(env, port=port):
        follower.join(60)
    assert "error" not in followed, followed
    assert followed["job"]["state"] == "cancelled" and "job" in followed["events"]


def test_following_a_job_rides_out_the_apis_redis_restarting(redis_server, tmp_path):
    """When the API lost its Redis, the job's event stream ended as if the job had: `hiviz
    submit --wait` then read the job's record (once Redis was back), found it still running
    and exited 1 (found by the reliability helper's second round). A stream that ends before
    the job did is now followed again."""
    import threading

    from api.client import HivizClient

    env = {**os.environ, "HIVIZ_REDIS_URL": redis_server.url, "HIVIZ_STORAGE_URL": (tmp_path / "s").as_uri()}
    token = subprocess.run([sys.executable, "-c", "from api.cli import main; main()", "token", "create",
                            "--tenant", "redis-restarts"], env=env, check=True, capture_output=True,
                           text=True).stdout.strip().splitlines()[-1]
    with hiviz_serve(env) as port:
        client = HivizClient(f"http://127.0.0.1:{port}", token)
        job_id = client.submit(SMALL_JOB)["id"]
        client.pause(job_id)  # it stays unfinished, whatever workers are up
        followed: dict = {}

        def follow():
            try:
                followed["job"] = client.wait(job_id, timeout=120)
            except Exception as exc:  # noqa: BLE001 (reported by the assertion below)
                followed["error"] = repr(exc)

        follower = threading.Thread(target=follow, daemon=True)
        follower.start()
        time.sleep(1)  # the follower is on the stream
        redis_server.restart()
        time.sleep(2)
        assert follower.is_alive(), followed
        client.cancel(job_id)
        follower.join(60)
    assert "error" not in followed, followed
    assert followed["job"]["state"] == "cancelled"
