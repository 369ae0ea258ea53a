"""Run redis-server with the command line a manifest gives it, on loopback, and read back what
Redis made of it: a typo in a flag or a value makes redis-server refuse to start."""

from __future__ import annotations

import subprocess
import time
from contextlib import contextmanager
from pathlib import Path

import redis

from worker.redis_server import free_port, redis_server_binary


@contextmanager
def redis_with_args(args: list[str], data_dir: Path, password: str | None = None):
    """Yield a client of redis-server started with `args` (after the binary name); port, bind
    address and data folder are overridden to keep it private to the test."""
    port = free_port()
    data_dir.mkdir(parents=True, exist_ok=True)
    cmd = [
        redis_server_binary(),
        *args,
        "--port",
        str(port),
        "--bind",
        "127.0.0.1",
        "--dir",
        str(data_dir),
        "--daemonize",
        "no",
    ]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    client = redis.Redis(host="127.0.0.1", port=port, password=password, decode_responses=True)
    try:
        deadline = time.monotonic() + 10
        while True:
            if proc.poll() is not None:
                raise AssertionError(f"redis-server refused {args}:\n{proc.stdout.read()}")
            try:
                client.ping()
                break
            except redis.exceptions.ConnectionError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.05)
        yield client
    finally:
        client.close()
        proc.terminate()
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def farm_persistence(client: redis.Redis) -> dict[str, str]:
    cfg = {}
    for key in ("appendonly", "appendfsync", "maxmemory-policy", "save"):
        cfg.update(client.config_get(key))
    return cfg
