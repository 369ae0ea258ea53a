"""`hiviz up`: a one-machine farm that renders a job and stops cleanly on Ctrl-C."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import psutil

from tests.farm.conftest import wait_for
from worker.client import submit_and_follow
from worker.redis_server import free_port
from worker.spec import JobSpec


def test_hiviz_up_runs_a_farm_and_ctrl_c_stops_all_of_it(tmp_path):
    port = free_port()
    env = {k: v for k, v in os.environ.items() if not k.startswith("HIVIZ_")}
    log = open(tmp_path / "up.log", "w")  # noqa: SIM115 (the child holds it)
    up = subprocess.Popen([sys.executable, "-c", "from api.cli import main; main()", "up", "--workers", "2",
                           "--redis-port", str(port), "--port", str(free_port()),  # not a developer's :8000
                           "--data", str(tmp_path / "farm")],
                          env=env, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
    try:
        wait_for(lambda: "farm up" in (tmp_path / "up.log").read_text(), 60, "the banner")
        children = psutil.Process(up.pid).children(recursive=True)
        assert len([c for c in children if "workerproc" in " ".join(c.cmdline())]) == 2
        assert any("redis-server" in c.name() for c in children)
        url = f"redis://127.0.0.1:{port}/0"
        # The client finds the farm's storage through Redis: no HIVIZ_STORAGE_URL needed.
        spec = JobSpec(scene="office:1", frames=(0, 1), width=64, height=64, window=32)
        job = submit_and_follow(spec, url, tmp_path / "out", progress=False, timeout=60)
        assert job["state"] == "finished" and (tmp_path / "out" / "frames" / "0001.exr").exists()
        assert (tmp_path / "out" / "plan.json").exists()  # as a local render writes it
    finally:
        os.killpg(up.pid, signal.SIGINT)  # Ctrl-C
        code = up.wait(60)
    assert code == 0, (tmp_path / "up.log").read_text()
    time.sleep(0.2)
    assert all(not c.is_running() or c.status() == psutil.STATUS_ZOMBIE for c in children)
    assert "stopped" in (tmp_path / "up.log").read_text()
    assert (tmp_path / "farm" / "redis" / "appendonlydir").exists()  # AOF on


def test_hiviz_up_starts_a_dead_worker_again_instead_of_stopping_the_farm(tmp_path):
    """One worker killed (as the kernel's OOM killer does) stopped the whole farm: the API,
    Redis and the healthy worker, with the job half done (found by the reliability helper).
    The dead one is started again; a job then runs to its end; Ctrl-C still stops everything."""
    port = free_port()
    env = {k: v for k, v in os.environ.items() if not k.startswith("HIVIZ_")}
    log_path = tmp_path / "up.log"
    up = subprocess.Popen([sys.executable, "-c", "from api.cli import main; main()", "up", "--workers", "2",
                           "--redis-port", str(port), "--data", str(tmp_path / "farm"), "--port", str(free_port())],
                          env=env, stdout=log_path.open("w"), stderr=subprocess.STDOUT, start_new_session=True)

    def workers():
        return [c for c in psutil.Process(up.pid).children(recursive=True)
                if "workerproc" in " ".join(c.cmdline()) and c.status() != psutil.STATUS_ZOMBIE
                and c.ppid() == up.pid]

    try:
        wait_for(lambda: "farm up" in log_path.read_text() and len(workers()) == 2, 60, "the farm")
        victim = workers()[0]
        victim.kill()
        wait_for(lambda: "starting it again" in log_path.read_text(), 30, "the restart")
        wait_for(lambda: len(workers()) == 2 and victim.pid not in [w.pid for w in workers()], 30,
                 "two workers again")
        spec = JobSpec(scene="office:1", frames=(0, 3), width=64, height=64, window=32)
        job = submit_and_follow(spec, f"redis://127.0.0.1:{port}/0", tmp_path / "out", progress=False,
                                timeout=120)
        assert job["state"] == "finished"
        assert up.poll() is None
    finally:
        os.killpg(up.pid, signal.SIGINT)
        code = up.wait(60)
    assert code == 0, log_path.read_text()


def test_hiviz_up_stops_with_an_error_when_a_worker_keeps_dying(tmp_path):
    """A crash loop (a worker killed again and again) stops the farm, saying so, and `hiviz up`
    exits 1: it exited 0, as after a Ctrl-C (found by the reliability helper's second round)."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("HIVIZ_")}
    log_path = tmp_path / "up.log"
    up = subprocess.Popen([sys.executable, "-c", "from api.cli import main; main()", "up", "--workers", "1",
                           "--redis-port", str(free_port()), "--data", str(tmp_path / "farm"),
                           "--port", str(free_port())],
                          env=env, stdout=log_path.open("w"), stderr=subprocess.STDOUT, start_new_session=True)
    try:
        wait_for(lambda: "farm up" in log_path.read_text(), 60, "the farm")
        deadline = time.monotonic() + 50
        while up.poll() is None and time.monotonic() < deadline:
            for c in psutil.Process(up.pid).children():
                if "workerproc" in " ".join(c.cmdline()):
                    c.kill()
            time.sleep(0.5)
        assert up.wait(60) == 1, log_path.read_text()
    finally:
        if up.poll() is None:
            os.killpg(up.pid, signal.SIGKILL)
    assert "times in 60 s; stopping" in log_path.read_text()


def test_hiviz_up_refuses_a_redis_port_another_server_holds(tmp_path):
    """With its port taken, `hiviz up` said it had started its own Redis, then joined the other
    farm and re-pointed that farm's storage at its own folder (found by the docs helper)."""
    import redis

    from worker.redis_server import RedisServer

    other = RedisServer(tmp_path / "other").start()
    try:
        r = redis.Redis.from_url(other.url, decode_responses=True)
        r.set("hiviz:config:storage_url", "file:///the/other/farm")
        env = {k: v for k, v in os.environ.items() if not k.startswith("HIVIZ_")}
        run = subprocess.run([sys.executable, "-c", "from api.cli import main; main()", "up", "--workers", "1",
                              "--redis-port", str(other.port), "--data", str(tmp_path / "second")],
                             env=env, check=False, capture_output=True, text=True, timeout=60)
        assert run.returncode == 1 and f"port {other.port}" in run.stderr and "in use" in run.stderr, run
        assert r.get("hiviz:config:storage_url") == "file:///the/other/farm"
        assert not r.keys("hiviz:worker:*")  # no worker of the second farm joined
    finally:
        other.stop()


def test_hiviz_worker_takes_comma_separated_queues_and_refuses_unknown_ones():
    """`--queues hiviz-high,hiviz-low` was one queue of that literal name, and `--queues bogus`
    a worker waiting for ever on a queue no job uses (found by the docs helper)."""
    import pytest

    from worker.workerproc import WorkerStartError, farm_queues

    assert farm_queues(["hiviz-high,hiviz-low"]) == ["hiviz-high", "hiviz-low"]
    assert farm_queues(["hiviz-low", "hiviz-high"]) == ["hiviz-low", "hiviz-high"]
    assert farm_queues(None) == ["hiviz-high", "hiviz-normal", "hiviz-low"]
    run = subprocess.run([sys.executable, "-c", "from api.cli import main; main()", "worker", "--queues",
                          "hiviz-high,bogus", "--url", "redis://127.0.0.1:1"], check=False,
                         capture_output=True, text=True, timeout=60)
    assert run.returncode == 2 and "no such queue 'bogus'" in run.stderr
    with pytest.raises(WorkerStartError):
        farm_queues(["high"])
