"""`hiviz worker` and `hiviz up`: the farm's processes."""

from __future__ import annotations

import importlib.util
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Annotated

import typer

WORKER_STOP_GRACE_S = 30.0
# A process of the farm that dies is started again, up to MAX_RESTARTS times in RESTART_WINDOW_S
# (a crash loop, a bad setting: then the whole farm stops and says so).
MAX_RESTARTS = 3
RESTART_WINDOW_S = 60.0
REDIS_START_S = 120.0


def register(app: typer.Typer) -> None:
    app.command("worker")(worker)
    app.command("up")(up)


def worker(
    queues: Annotated[list[str] | None, typer.Option(
        "--queues", "-q", help="queues to serve, in priority order (default: hiviz-high, "
        "hiviz-normal, hiviz-low)")] = None,
    url: Annotated[str | None, typer.Option(
        "--url", help="Redis URL (default: HIVIZ_REDIS_URL, else redis://127.0.0.1:6379/0)")] = None,
    name: Annotated[str | None, typer.Option(help="worker name (default: host.pid.xxxx)")] = None,
    burst: Annotated[bool, typer.Option(help="exit when the queues are empty")] = False,
) -> None:
    """Run one farm worker: renders, assembles and finishes tasks from the queues."""
    from worker.workerproc import WorkerStartError, run_worker

    try:
        run_worker(queues, url, name, burst)
    except WorkerStartError as exc:
        typer.echo(f"hiviz worker: {exc}", err=True)
        raise typer.Exit(2)


def up(
    workers: Annotated[int, typer.Option("--workers", "-w", min=1, help="worker processes")] = 2,
    port: Annotated[int, typer.Option(help="API port (when the API is installed)")] = 8000,
    redis_port: Annotated[int, typer.Option(help="redis-server port")] = 6379,
    data: Annotated[Path, typer.Option(help="folder for Redis data and (by default) results")] = Path("hiviz-data"),
    storage: Annotated[str | None, typer.Option(
        help="results storage URL (default: HIVIZ_STORAGE_URL, else DATA/storage)")] = None,
    no_auth: Annotated[bool, typer.Option(
        "--no-auth", help="single-user mode without tokens (the API binds to 127.0.0.1 only)")] = False,
) -> None:
    """A one-machine farm: redis-server (AOF on, noeviction), N workers and the API. Ctrl-C stops it."""
    from worker.dispatch import Farm
    from worker.redis_server import RedisServer

    data = data.resolve()
    storage_url = storage or os.environ.get("HIVIZ_STORAGE_URL") or (data / "storage").as_uri()
    server = RedisServer(data / "redis", port=redis_port)
    try:
        server.start()
    except RuntimeError as exc:
        typer.echo(f"hiviz up: {exc}", err=True)
        raise typer.Exit(1)
    env = {**os.environ, "HIVIZ_REDIS_URL": server.url, "HIVIZ_STORAGE_URL": storage_url,
           "HIVIZ_HOST": "127.0.0.1", "HIVIZ_PORT": str(port)}
    if no_auth:
        env["HIVIZ_NO_AUTH"] = "1"
    os.environ.update({"HIVIZ_REDIS_URL": server.url, "HIVIZ_STORAGE_URL": storage_url})
    from worker.settings import get_settings

    get_settings.cache_clear()
    Farm(server.url).register_storage(overwrite=True)

    children: list[tuple[str, subprocess.Popen]] = []
    commands: dict[str, list[str]] = {}
    exits: dict[str, list[float]] = {}
    stopping = {"now": False, "failed": False}  # failed: the farm stops because a process kept dying

    def launch(label: str, argv: list[str]) -> None:
        # Own sessions: Ctrl-C reaches only us, and we stop everything in order.
        commands[label] = argv
        children.append((label, subprocess.Popen(argv, env=env, start_new_session=True)))

    def restart_or_stop(label: str, code: int | None) -> None:
        """A process of the farm that died is started again (a killed worker's task is re-queued
        by the others' reaper meanwhile), unless it keeps dying: then everything stops."""
        now = time.monotonic()
        recent = exits[label] = [t for t in exits.get(label, []) if now - t < RESTART_WINDOW_S] + [now]
        if len(recent) > MAX_RESTARTS:
            typer.echo(f"hiviz up: {label} exited with {code}, {len(recent)} times in "
                       f"{RESTART_WINDOW_S:.0f} s; stopping", err=True)
            stopping["now"] = stopping["failed"] = True
            return
        typer.echo(f"hiviz up: {label} exited with {code}; starting it again", err=True)
        if label != "redis":
            launch(label, commands[label])
            return
        try:
            server.start(timeout=REDIS_START_S)  # reading a large append-only file back takes a while
        except RuntimeError as exc:
            typer.echo(f"hiviz up: {exc}; stopping", err=True)
            stopping["now"] = stopping["failed"] = True

    def on_signal(signum, frame):
        stopping["now"] = True

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    try:
        for i in range(workers):
            launch(f"worker {i + 1}", [sys.executable, "-m", "worker.workerproc", "--url", server.url])
        api_line = "API: not installed"
        if importlib.util.find_spec("api.app") is not None:
            from api.cli.service import GRACEFUL_SHUTDOWN_S, HTTP_PROTOCOL, MAX_REQUEST_HEAD_BYTES

            launch("api", [sys.executable, "-m", "uvicorn", "api.app:app", "--host", "127.0.0.1",
                           "--port", str(port), "--http", HTTP_PROTOCOL,
                           "--h11-max-incomplete-event-size", str(MAX_REQUEST_HEAD_BYTES),
                           "--timeout-graceful-shutdown", str(GRACEFUL_SHUTDOWN_S)])
            api_line = f"API: http://127.0.0.1:{port}/"
            if no_auth:
                api_line += " (NO AUTH: single-user mode, loopback only)"
        typer.echo(f"hiviz farm up: Redis {server.url} (data {server.data_dir}), {workers} workers, "
                   f"storage {storage_url}; {api_line}. Ctrl-C stops it.")
        while not stopping["now"]:
            for label, proc in list(children):
                if proc.poll() is not None and not stopping["now"]:
                    children.remove((label, proc))
                    restart_or_stop(label, proc.returncode)
            if server.proc.poll() is not None and not stopping["now"]:
                restart_or_stop("redis", server.proc.returncode)
            time.sleep(0.3)
    finally:
        # Stop everything even when stdout is gone (`hiviz up | head`): a failed echo must not
        # leave the workers and redis-server running on their own.
        _say("hiviz up: stopping workers (running tasks are handed back)...")
        _stop_all(children)
        server.stop()
        _say("hiviz up: stopped")
    if stopping["failed"]:
        raise typer.Exit(1)


def _say(message: str) -> None:
    try:
        typer.echo(message)
    except OSError:  # BrokenPipeError: nobody reads our output any more
        pass


def _stop_all(children: list[tuple[str, subprocess.Popen]]) -> None:
    for _label, proc in children:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)  # warm shutdown: the current task is handed back
    deadline = time.monotonic() + WORKER_STOP_GRACE_S
    for _label, proc in children:
        try:
            proc.wait(max(0.1, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
