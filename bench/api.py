"""API benchmark: GET /v1/jobs/{id} latency at a fixed request rate while two workers render,
and 1,000 small jobs submitted through the API (none lost, the queues drain).

    .venv/bin/python bench/api.py [--rate 200] [--seconds 20] [--jobs 1000] [--json out.json]

Everything runs on this machine over loopback: a private redis-server, the API (one uvicorn
process, as `hiviz up` starts it), two farm workers, and the load generator. The load is open
loop: request i is due at t0 + i / rate and its latency is measured from when it was due, so a
slow server cannot hide its queueing by slowing the client down (no coordinated omission).
`--nice N` runs the workers at a lower CPU priority than the API (what a one-machine farm
should do: rendering can wait a millisecond, a person looking at the dashboard should not).
"""

from __future__ import annotations

import argparse
import asyncio
import http.client
import json
import os
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from urllib.parse import urlsplit

import httpx
import psutil
import redis

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from worker.redis_server import RedisServer, free_port

# A job that keeps two workers busy for the whole latency run.
RENDER_JOB = {"scene": "office:2", "width": 256, "height": 256, "window": 64,
              "frames": [0, 239], "chunk": 4}
SMALL_JOB = {"scene": "office:1", "width": 64, "height": 64, "window": 64, "frames": [0, 0]}


def start(cmd: list[str], env: dict, log: Path) -> subprocess.Popen:
    return subprocess.Popen(cmd, env=env, stdout=log.open("w"), stderr=subprocess.STDOUT,
                            start_new_session=True, cwd=ROOT)


def wait_until(predicate, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return
        time.sleep(0.2)
    raise RuntimeError(f"timed out waiting for {what}")


def percentile(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, round(q / 100 * (len(ordered) - 1)))]


def load(url: str, token: str, path: str, rate: float, seconds: float,
         threads: int = 16) -> dict:
    """Open-loop GETs: request i is due at t0 + i / rate, sent by thread i % threads over its
    own keep-alive connection (http.client: the client must cost far less than the server).
    Each connection is opened and used a few times before t0, as a dashboard's or a CLI's is."""
    n = int(rate * seconds)
    host = urlsplit(url)
    latencies: list[float] = []
    errors: dict[str, int] = {}
    lock = threading.Lock()
    ready = threading.Barrier(threads + 1)
    start = {}

    def run(k: int) -> None:
        conn = http.client.HTTPConnection(host.hostname, host.port, timeout=10)
        headers = {"Authorization": f"Bearer {token}"}
        for _ in range(3):  # warm up: the connection is open and the server has served it
            conn.request("GET", path, headers=headers)
            conn.getresponse().read()
        ready.wait()
        t0 = start["t0"]
        mine = []
        for i in range(k, n, threads):
            due = t0 + i / rate
            delay = due - time.perf_counter()
            if delay > 0:
                time.sleep(delay)
            try:
                conn.request("GET", path, headers=headers)
                response = conn.getresponse()
                response.read()
                status = response.status
            except (OSError, http.client.HTTPException) as exc:
                conn.close()
                conn = http.client.HTTPConnection(host.hostname, host.port, timeout=10)
                with lock:
                    errors[type(exc).__name__] = errors.get(type(exc).__name__, 0) + 1
                continue
            if status != 200:
                with lock:
                    errors[str(status)] = errors.get(str(status), 0) + 1
            mine.append((time.perf_counter() - due) * 1000.0)
            if os.environ.get("HIVIZ_BENCH_SLOW") and mine[-1] > 50:
                print(f"slow {i / rate:7.3f} s {mine[-1]:6.1f} ms", flush=True)
        conn.close()
        with lock:
            latencies.extend(mine)

    pool = [threading.Thread(target=run, args=(k,)) for k in range(threads)]
    for t in pool:
        t.start()
    start["t0"] = time.perf_counter() + 0.2
    ready.wait()
    for t in pool:
        t.join()
    elapsed = time.perf_counter() - start["t0"]
    return {"requests": n, "ok": len(latencies), "errors": errors, "rate_target": rate,
            "rate_achieved": round(len(latencies) / elapsed, 1),
            "p50_ms": round(percentile(latencies, 50), 2), "p90_ms": round(percentile(latencies, 90), 2),
            "p99_ms": round(percentile(latencies, 99), 2), "max_ms": round(max(latencies), 2),
            "mean_ms": round(statistics.fmean(latencies), 2)}


async def submit_many(url: str, token: str, count: int, concurrency: int = 8) -> tuple[list[str], float]:
    ids: list[str] = []
    queue = list(range(count))
    async with httpx.AsyncClient(base_url=url, headers={"Authorization": f"Bearer {token}"},
                                 timeout=60) as client:
        async def worker():
            while queue:
                i = queue.pop()
                response = await client.post("/v1/jobs", json=SMALL_JOB,
                                             headers={"Idempotency-Key": f"bench-{i}"})
                response.raise_for_status()
                ids.append(response.json()["id"])

        t0 = time.perf_counter()
        await asyncio.gather(*(worker() for _ in range(concurrency)))
        return ids, time.perf_counter() - t0


def main() -> int:
    if os.environ.get("HIVIZ_BENCH_TRACE"):
        import faulthandler

        faulthandler.dump_traceback_later(float(os.environ["HIVIZ_BENCH_TRACE"]), repeat=True)
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rate", type=float, default=200.0)
    parser.add_argument("--seconds", type=float, default=20.0)
    parser.add_argument("--jobs", type=int, default=1000)
    parser.add_argument("--drain-timeout", type=float, default=1800.0)
    parser.add_argument("--json", type=Path, default=None)
    parser.add_argument("--nice", type=int, default=0,
                        help="run the workers at this nice level (0: same priority as the API)")
    parser.add_argument("--idle", action="store_true",
                        help="measure with the render job paused (the API alone)")
    args = parser.parse_args()

    tmp = Path(tempfile.mkdtemp(prefix="hiviz-bench-api-"))
    server = RedisServer(tmp / "redis").start()
    port = free_port()
    env = {**os.environ, "HIVIZ_REDIS_URL": server.url, "HIVIZ_STORAGE_URL": (tmp / "storage").as_uri(),
           "HIVIZ_CACHE_DIR": str(tmp / "cache"), "HIVIZ_TENANT_MAX_INFLIGHT": str(args.jobs + 10),
           "HIVIZ_PORT": str(port)}
    url = f"http://127.0.0.1:{port}"
    procs = []
    result: dict = {"machine": {"cpus": os.cpu_count()}, "config": vars(args) | {"json": None}}
    try:
        procs.append(start([sys.executable, "-m", "uvicorn", "api.app:app", "--host", "127.0.0.1",
                            "--port", str(port), "--log-level", "warning"], env, tmp / "api.log"))
        for i in (1, 2):
            nice = ["nice", "-n", str(args.nice)] if args.nice else []
            procs.append(start([*nice, sys.executable, "-m", "worker.workerproc", "--url", server.url,
                                "--name", f"bench-w{i}"], env, tmp / f"w{i}.log"))
        wait_until(lambda: _ok(url + "/healthz"), 60, "the API")
        r = redis.Redis.from_url(server.url, decode_responses=True)
        wait_until(lambda: all(r.exists(f"hiviz:worker:bench-w{i}") for i in (1, 2)), 60, "workers")
        from api.app.records import Records

        token = Records(r).create_token("bench")
        client = httpx.Client(base_url=url, headers={"Authorization": f"Bearer {token}"}, timeout=60)

        # 1. Latency of a job's status while two workers render it.
        job = client.post("/v1/jobs", json=RENDER_JOB).json()
        wait_until(lambda: client.get(f"/v1/jobs/{job['id']}").json()["state"] == "running", 60,
                   "the render job to start")
        if args.idle:
            client.post(f"/v1/jobs/{job['id']}/pause")
            time.sleep(2.0)
        before = client.get(f"/v1/jobs/{job['id']}").json()["progress"]["windows_done"]
        api_proc = psutil.Process(procs[0].pid)
        cpu0 = sum(api_proc.cpu_times()[:2])
        stats = load(url, token, f"/v1/jobs/{job['id']}", args.rate, args.seconds)
        stats["api_cpu_ms_per_request"] = round(
            (sum(api_proc.cpu_times()[:2]) - cpu0) * 1000.0 / max(1, stats["ok"]), 3)
        after = client.get(f"/v1/jobs/{job['id']}").json()
        stats["windows_rendered_meanwhile"] = after["progress"]["windows_done"] - before
        stats["job_state_after"] = after["state"]
        result["get_job"] = stats
        print(f"GET /v1/jobs/{{id}} at {args.rate:g}/s for {args.seconds:g} s while 2 workers "
              f"render: p50 {stats['p50_ms']} ms, p99 {stats['p99_ms']} ms, max {stats['max_ms']} "
              f"ms, {stats['ok']}/{stats['requests']} ok, {stats['windows_rendered_meanwhile']} "
              f"windows rendered meanwhile, API CPU {stats['api_cpu_ms_per_request']} ms/request",
              flush=True)
        client.post(f"/v1/jobs/{job['id']}/cancel")

        # 2. Many small jobs: none lost, the queues drain.
        ids, submit_s = asyncio.run(submit_many(url, token, args.jobs))
        t0 = time.perf_counter()

        def drained() -> bool:
            listed = client.get("/v1/jobs", params={"state": "finished", "limit": 1}).json()
            return listed["total"] >= args.jobs

        wait_until(drained, args.drain_timeout, f"{args.jobs} jobs to finish")
        drain_s = time.perf_counter() - t0
        states: dict[str, int] = {}
        for i in range(0, len(ids), 200):
            for job_id in ids[i:i + 200]:
                st = r.hget(f"hiviz:job:{job_id}", "state") or "missing"
                states[st] = states.get(st, 0) + 1
        from rq import Queue

        depths = {q: Queue(q, connection=redis.Redis.from_url(server.url)).count
                  for q in ("hiviz-high", "hiviz-normal", "hiviz-low")}
        result["many_jobs"] = {
            "submitted": len(ids), "unique_ids": len(set(ids)), "states": states,
            "submit_s": round(submit_s, 2), "submit_per_s": round(len(ids) / submit_s, 1),
            "drain_s": round(drain_s, 1), "jobs_per_s": round(len(ids) / (submit_s + drain_s), 2),
            "queue_depths_after": depths,
            "listed_by_api": client.get("/v1/jobs", params={"limit": 1}).json()["total"]}
        m = result["many_jobs"]
        print(f"{m['submitted']} jobs submitted in {m['submit_s']} s ({m['submit_per_s']}/s), "
              f"{states.get('finished', 0)} finished, drained {m['drain_s']} s after the last "
              f"submit; queues after: {depths}", flush=True)
    finally:
        for p in procs:
            p.terminate()
        for p in procs:
            try:
                p.wait(30)
            except subprocess.TimeoutExpired:
                p.kill()
        server.stop()
    if args.json:
        args.json.write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps(result, indent=2))
    ok = result["many_jobs"]["states"].get("finished", 0) == args.jobs
    return 0 if ok else 1


def _ok(url: str) -> bool:
    try:
        return httpx.get(url, timeout=1).status_code == 200
    except httpx.HTTPError:
        return False


if __name__ == "__main__":
    sys.exit(main())
