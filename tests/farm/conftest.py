"""Fixtures of the farm tests: a real redis-server for the session, real worker processes.

Workers run as `python -m worker.workerproc` subprocesses and are stopped with real signals. The
heartbeat timings are shortened (TTL 4 s instead of 12 s) so the reliability tests finish sooner;
the bound they check is the farm's 60 s.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import psutil
import pytest
import redis

from tests import waiting
from worker.redis_server import RedisServer
from worker.settings import FarmSettings

FAST = {"HIVIZ_HEARTBEAT_INTERVAL": "0.5", "HIVIZ_HEARTBEAT_TTL": "4", "HIVIZ_REAPER_INTERVAL": "1",
        "HIVIZ_RECONCILE_INTERVAL": "2", "HIVIZ_RETRY_BACKOFF": "[1, 1]"}


@pytest.fixture(scope="session", autouse=True)
def host_cache(tmp_path_factory):
    """The scene-pack cache of this test session's own renders (not the user's ~/.cache)."""
    from worker.settings import get_settings

    previous = os.environ.get("HIVIZ_CACHE_DIR")
    os.environ["HIVIZ_CACHE_DIR"] = str(tmp_path_factory.mktemp("host-cache"))
    get_settings.cache_clear()
    yield
    if previous is None:
        os.environ.pop("HIVIZ_CACHE_DIR", None)
    else:
        os.environ["HIVIZ_CACHE_DIR"] = previous
    get_settings.cache_clear()


@pytest.fixture(scope="session")
def redis_server(tmp_path_factory):
    server = RedisServer(tmp_path_factory.mktemp("redis")).start()
    yield server
    server.stop()


@pytest.fixture
def redis_url(redis_server):
    client = redis.Redis.from_url(redis_server.url)
    client.flushall()
    client.close()
    return redis_server.url


@pytest.fixture
def storage_url(tmp_path):
    return (tmp_path / "storage").as_uri()


@dataclass
class WorkerProc:
    proc: subprocess.Popen
    name: str
    log: Path

    def horse_pids(self) -> list[int]:
        try:
            return [c.pid for c in psutil.Process(self.proc.pid).children() if c.is_running()]
        except psutil.NoSuchProcess:
            return []


@dataclass
class FarmHarness:
    """A farm for one test: settings, environment, and the workers it started."""

    redis_url: str
    storage_url: str
    tmp: Path
    env: dict
    workers: list[WorkerProc] = field(default_factory=list)

    def settings(self, **overrides) -> FarmSettings:
        values = {k[len("HIVIZ_"):].lower(): _parse(v) for k, v in self.env.items()
                  if k.startswith("HIVIZ_")}
        values.update(overrides)
        return FarmSettings(**values)

    def farm(self, **overrides):
        from worker.dispatch import Farm

        return Farm(self.redis_url, self.settings(**overrides))

    def start_worker(self, *args: str, **env) -> WorkerProc:
        """A worker process named w1, w2, ...; `args` go to its command line (`--queues ...`)."""
        name = f"w{len(self.workers) + 1}"
        log = self.tmp / f"{name}.log"
        proc = subprocess.Popen(
            [sys.executable, "-m", "worker.workerproc", "--url", self.redis_url, "--name", name, *args],
            env={**self.env, **env}, stdout=open(log, "w"), stderr=subprocess.STDOUT,  # noqa: SIM115
            start_new_session=True)
        worker = WorkerProc(proc, name, log)
        self.workers.append(worker)
        return worker

    def wait_workers_alive(self, names=None, timeout: float = 30.0) -> None:
        from worker.state import FarmState

        state = FarmState(redis.Redis.from_url(self.redis_url))
        names = set(names or [w.name for w in self.workers if w.proc.poll() is None])
        wait_for(lambda: names <= set(state.live_workers()), timeout, f"workers {names} alive",
                 self)

    def logs(self) -> str:
        return "\n".join(f"--- {w.name}\n{w.log.read_text()[-4000:]}" for w in self.workers)

    def stop(self) -> None:
        for w in self.workers:
            if w.proc.poll() is None:
                w.proc.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + 15
        for w in self.workers:
            try:
                w.proc.wait(max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                w.proc.kill()
                w.proc.wait()


def _parse(text: str):
    try:
        return json.loads(text)
    except ValueError:
        return text


def wait_for(predicate, timeout: float, what: str, harness: FarmHarness | None = None,
             interval: float = 0.1):
    """tests.waiting.wait_for, with the harness's worker logs in the failure."""
    return waiting.wait_for(predicate, timeout, what, interval,
                            logs=harness.logs if harness else lambda: "")


@pytest.fixture
def harness(redis_url, storage_url, tmp_path):
    env = {**os.environ, "HIVIZ_REDIS_URL": redis_url, "HIVIZ_STORAGE_URL": storage_url,
           **FAST}  # HIVIZ_CACHE_DIR: the session's host cache, shared like a real host's
    h = FarmHarness(redis_url, storage_url, tmp_path, env)
    yield h
    h.stop()
