"""Fixtures of the API tests: a real redis-server, the API in a uvicorn process, real farm
workers in subprocesses, and one httpx client per fresh tenant.

The API runs with small limits (256 KiB uploads, 3 jobs in flight per tenant) so the limit tests
are quick. A second API on another Redis database, with no workers, serves schemathesis: what it
generates is never rendered.
"""

from __future__ import annotations

import os
import secrets
import signal
import subprocess
import sys
from pathlib import Path

import httpx
import pytest
import redis

from tests.waiting import wait_for
from worker.redis_server import RedisServer, free_port

UPLOAD_LIMIT = 256 << 10
MAX_INFLIGHT = 3
MAX_STREAMS = 6  # event streams per tenant (the browser tests open one a page)
ARTIFACTS = Path(__file__).resolve().parents[1] / "artifacts"
FAST = {"HIVIZ_HEARTBEAT_INTERVAL": "0.5", "HIVIZ_HEARTBEAT_TTL": "4",
        "HIVIZ_REAPER_INTERVAL": "1", "HIVIZ_RECONCILE_INTERVAL": "2",
        "HIVIZ_RETRY_BACKOFF": "[1, 1]"}
SMALL_JOB = {"scene": "office:1", "width": 64, "height": 64, "window": 32, "frames": [0, 3],
             "chunk": 2}


class ApiServer:
    def __init__(self, env: dict, log: Path):
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.env = {**env, "HIVIZ_PORT": str(self.port)}
        self.log = log
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "uvicorn", "api.app:app", "--host", "127.0.0.1", "--port",
             str(self.port), "--log-level", "warning"],
            env=self.env, stdout=log.open("w"), stderr=subprocess.STDOUT, start_new_session=True)
        wait_for(self._up, 60, "the API to answer /healthz", logs=self.logs)

    def _up(self) -> bool:
        if self.proc.poll() is not None:
            raise AssertionError(f"the API exited with {self.proc.returncode}\n{self.logs()}")
        try:
            return httpx.get(self.url + "/healthz", timeout=1).status_code == 200
        except httpx.HTTPError:
            return False

    def logs(self) -> str:
        return self.log.read_text()[-6000:] if self.log.exists() else ""

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()


@pytest.fixture(scope="session")
def redis_server(tmp_path_factory):
    server = RedisServer(tmp_path_factory.mktemp("redis")).start()
    yield server
    server.stop()


@pytest.fixture(scope="session")
def farm_env(redis_server, tmp_path_factory):
    root = tmp_path_factory.mktemp("farm")
    return {**os.environ, "HIVIZ_REDIS_URL": redis_server.url,
            "HIVIZ_STORAGE_URL": (root / "storage").as_uri(), "HIVIZ_CACHE_DIR": str(root / "cache"),
            "HIVIZ_MAX_UPLOAD_BYTES": str(UPLOAD_LIMIT),
            "HIVIZ_TENANT_MAX_INFLIGHT": str(MAX_INFLIGHT), "HIVIZ_SSE_POLL_MS": "1000",
            "HIVIZ_MAX_STREAMS_PER_TENANT": str(MAX_STREAMS), **FAST}


@pytest.fixture(scope="session")
def storage_root(farm_env) -> Path:
    return Path(farm_env["HIVIZ_STORAGE_URL"][len("file://"):])


@pytest.fixture(scope="session")
def api(farm_env, tmp_path_factory):
    server = ApiServer(farm_env, tmp_path_factory.mktemp("api") / "api.log")
    yield server
    server.stop()


@pytest.fixture(scope="session")
def workers(farm_env, api, tmp_path_factory):
    """Two farm workers, as `hiviz up` starts them."""
    logs = tmp_path_factory.mktemp("workers")
    procs = []
    for i in (1, 2):
        log = logs / f"w{i}.log"
        procs.append((subprocess.Popen(
            [sys.executable, "-m", "worker.workerproc", "--url", farm_env["HIVIZ_REDIS_URL"],
             "--name", f"apitest-w{i}"], env=farm_env, stdout=log.open("w"),
            stderr=subprocess.STDOUT, start_new_session=True), log))
    client = redis.Redis.from_url(farm_env["HIVIZ_REDIS_URL"], decode_responses=True)
    wait_for(lambda: all(client.exists(f"hiviz:worker:apitest-w{i}") for i in (1, 2)), 60,
             "two live workers", logs=lambda: "\n".join(p[1].read_text()[-3000:] for p in procs))
    yield [p for p, _ in procs]
    for p, _ in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
    for p, _ in procs:
        try:
            p.wait(20)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


def create_token(redis_url: str, tenant: str) -> str:
    from api.app.records import Records

    return Records(redis.Redis.from_url(redis_url, decode_responses=True)).create_token(tenant)


@pytest.fixture
def make_tenant(api, farm_env):
    """A function making (name, client) for a new tenant of the API."""
    clients = []

    def make(prefix: str = "t") -> tuple[str, httpx.Client]:
        name = f"{prefix}-{secrets.token_hex(4)}"
        token = create_token(farm_env["HIVIZ_REDIS_URL"], name)
        client = httpx.Client(base_url=api.url, headers={"Authorization": f"Bearer {token}"},
                              timeout=60)
        client.token = token
        clients.append(client)
        return name, client

    yield make
    for c in clients:
        c.close()


@pytest.fixture
def blob_of(farm_env):
    """The blob (its key in storage and in the records) of a scene as the API answered it: the
    tenant's own (api.app.scenes.tenant_blob), not its `sha256`."""
    client = redis.Redis.from_url(farm_env["HIVIZ_REDIS_URL"], decode_responses=True)
    return lambda scene: client.hget(f"hiviz:api:scene:{scene['id']}", "sha")


@pytest.fixture
def tenant(make_tenant) -> httpx.Client:
    return make_tenant()[1]


def wait_job(client: httpx.Client, job_id: str, states=("finished", "failed", "cancelled"),
             timeout: float = 120.0) -> dict:
    def done():
        job = client.get(f"/v1/jobs/{job_id}").json()
        return job if job["state"] in states else None

    return wait_for(done, timeout, f"job {job_id} to reach {states}", interval=0.2)


@pytest.fixture(scope="session")
def finished_job(api, workers, farm_env):
    """One small job rendered to the end, shared by the result, event and browser tests."""
    token = create_token(farm_env["HIVIZ_REDIS_URL"], f"results-{secrets.token_hex(3)}")
    client = httpx.Client(base_url=api.url, headers={"Authorization": f"Bearer {token}"},
                          timeout=60)
    client.token = token
    job = client.post("/v1/jobs", json=SMALL_JOB).json()
    final = wait_job(client, job["id"])
    assert final["state"] == "finished", final
    yield client, final
    client.close()
