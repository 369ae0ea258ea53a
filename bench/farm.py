"""Farm benchmark: one 48-frame 512 x 512 office job with 1 and with 2 worker processes.

    .venv/bin/python bench/farm.py [--scene office:6] [--algorithm hzb] [--samples 16] [--frames 48]
                                   [--json out.json] [--no-warm]

Starts its own redis-server (AOF on, noeviction) and storage in a temporary folder, runs the job
with one worker and then with two (fresh job ids, same spec), and reports from job.json and
windows.json:
- cold start: with --warm (the default) the scene pack is built into the host's pack cache before
  the timed runs, as ingestion precedes jobs in real use, and its time is reported on its own
  line; with --no-warm the first run's first worker builds it (its wall time includes it);
- throughput: frames per second of wall time (submit to finished), and the 2 : 1 ratio;
- farm overhead: worker time not spent rendering windows, i.e. workers x wall - sum of window
  render times, split into frame assembly (reading parts, stitching, publishing) and encoding
  (EXR/PNG/stats writers, which a whole-frame render pays too) and the rest (queueing, forks,
  task bookkeeping, part writes, idle tail), as a share of the sum of window render times; the
  idle tail (a worker with nothing left while another still renders: load imbalance, not
  queueing, storage or stitching) is also shown apart;
- agreement of windows.json with the wall time: its first start to last end span against the
  job's wall time, and the sum of render times over workers against it.
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from worker.dispatch import Farm
from worker.redis_server import RedisServer
from worker.settings import FarmSettings
from worker.spec import JobSpec
from worker.state import FarmState


def cache_dir(tmp: Path) -> Path:
    """The host's pack cache of the benchmark's workers (HIVIZ_CACHE_DIR)."""
    return tmp / "cache"


def warm_pack(scene: str, storage_url: str, cache_dir: Path) -> float:
    """Build (or fetch) the scene's pack into the host cache the workers use; seconds taken."""
    from worker.scenes import builtin_pack, fetch_pack, is_builtin
    from worker.storage import Storage

    clock = time.perf_counter()
    if not is_builtin(scene):
        fetch_pack(scene, Storage(storage_url), cache_dir)
    elif builtin_pack(scene, cache_dir) is None:
        print(f"note: {scene} is a scene file, not a procedural scene: nothing to pre-build")
    return time.perf_counter() - clock


def run(spec: JobSpec, workers: int, server: RedisServer, storage_url: str, tmp: Path) -> dict:
    env = {**os.environ, "HIVIZ_REDIS_URL": server.url, "HIVIZ_STORAGE_URL": storage_url,
           "HIVIZ_CACHE_DIR": str(cache_dir(tmp))}
    logs = [open(tmp / f"worker{workers}-{i}.log", "w") for i in range(workers)]  # noqa: SIM115
    procs = [subprocess.Popen([sys.executable, "-m", "worker.workerproc", "--url", server.url,
                               "--name", f"bench{workers}-{i + 1}"], env=env, cwd=ROOT,
                              stdout=logs[i], stderr=subprocess.STDOUT)
             for i in range(workers)]
    try:
        state = FarmState.from_url(server.url)
        deadline = time.monotonic() + 60
        while len(state.live_workers()) < workers:
            if time.monotonic() > deadline:
                raise RuntimeError("workers did not start")
            time.sleep(0.1)
        farm = Farm(server.url, FarmSettings(redis_url=server.url, storage_url=storage_url))
        job_id = farm.submit(spec, workers=workers)
        while state.job_state(job_id) not in ("finished", "failed", "cancelled"):
            time.sleep(0.2)
        if state.job_state(job_id) != "finished":
            raise RuntimeError(f"job {job_id} {state.job_state(job_id)}: {state.job(job_id)['reason']}")
        store = farm.store(job_id)
        job = store.storage.read_json("job.json")
        windows = store.storage.read_json("windows.json")["windows"]
    finally:
        for p in procs:
            p.terminate()
        for p in procs:
            p.wait(30)
        for f in logs:
            f.close()
    return metrics(job, windows, workers)


def metrics(job: dict, windows: list[dict], workers: int) -> dict:
    wall = job["finished_at"] - job["created_at"]
    render_s = sum(w["render_ms"] for w in windows) / 1000
    asm = job["timing"]["assembly"]
    assembly_s = asm["read_s"] + asm["stitch_s"] + asm["publish_s"]
    encode_s = asm["encode_s"]
    overhead_s = workers * wall - render_s
    span = max(w["end"] for w in windows) - min(w["start"] for w in windows)
    # Load imbalance at the end: a worker with no task left while another still renders.
    last_end = max(w["end"] for w in windows)
    tail_idle_s = sum(last_end - max(w["end"] for w in windows if w["worker"] == name)
                      for name in {w["worker"] for w in windows})
    within, between = [], []  # gaps between one window render and the next on the same worker
    for name in {w["worker"] for w in windows}:
        mine = sorted((w for w in windows if w["worker"] == name), key=lambda w: w["start"])
        for a, b in itertools.pairwise(mine):
            same_task = a["window"] == b["window"] and b["frame"] == a["frame"] + 1
            (within if same_task else between).append(1000 * (b["start"] - a["end"]))
    return {
        "workers": workers, "frames": job["plan"]["frames"], "windows_per_frame": job["plan"]["windows"],
        "tasks": job["plan"]["tasks"], "wall_s": wall, "frames_per_s": job["plan"]["frames"] / wall,
        "render_s": render_s, "overhead_s": overhead_s, "overhead_pct": 100 * overhead_s / render_s,
        "assembly_s": assembly_s, "encode_s": encode_s,
        "rest_s": overhead_s - assembly_s - encode_s,
        "farm_overhead_pct": 100 * (overhead_s - encode_s) / render_s,
        "tail_idle_s": tail_idle_s,
        "farm_overhead_busy_pct": 100 * (overhead_s - encode_s - tail_idle_s) / render_s,
        "windows_span_s": span, "render_s_per_worker": render_s / workers,
        "first_window_start_s": min(w["start"] for w in windows),
        "gap_within_task_ms": sum(within) / max(1, len(within)),
        "gap_between_tasks_ms": sum(between) / max(1, len(between)),
        # A task's first frame pays what a fresh work horse builds (and, for hzb, starts without
        # the previous frame's visible set); the later frames of its chunk do not.
        "first_frame_of_task_ms": _mean(w["render_ms"] for w in windows if _first_of_task(w, windows)),
        "later_frames_ms": _mean(w["render_ms"] for w in windows if not _first_of_task(w, windows)),
    }


def _first_of_task(w: dict, windows: list[dict]) -> bool:
    return not any(v["window"] == w["window"] and v["frame"] == w["frame"] - 1 and v["worker"] == w["worker"]
                   and 0 <= w["start"] - v["end"] < 1.0 for v in windows)


def _mean(values) -> float:
    values = list(values)
    return sum(values) / max(1, len(values))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--scene", default="office:6")
    ap.add_argument("--frames", type=int, default=48)
    ap.add_argument("--size", type=int, default=512)
    ap.add_argument("--algorithm", default="hzb", choices=["hzb", "zbuffer", "tiling"])
    ap.add_argument("--samples", type=int, default=16)
    ap.add_argument("--window", default="256", help="pixels, or auto (256 is what auto picks for two workers here)")
    ap.add_argument("--chunk", type=int, default=8)
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--warm", action=argparse.BooleanOptionalAction, default=True,
                    help="build the scene pack into the host cache before the timed runs")
    args = ap.parse_args()
    window = args.window if args.window == "auto" else int(args.window)
    spec = JobSpec(scene=args.scene, frames=(0, args.frames - 1), width=args.size, height=args.size,
                   algorithm=args.algorithm, samples=args.samples, window=window, chunk=args.chunk)
    with tempfile.TemporaryDirectory(prefix="hiviz-bench-") as tmp_name:
        tmp = Path(tmp_name)
        storage_url = (tmp / "storage").as_uri()
        cold_s = warm_pack(spec.scene, storage_url, cache_dir(tmp)) if args.warm else None
        server = RedisServer(tmp / "redis").start()
        try:
            results = [run(spec, n, server, storage_url, tmp) for n in (1, 2)]
        finally:
            server.stop()
    one, two = results
    summary = {"spec": spec.to_json(), "runs": results, "warm": args.warm, "cold_start_s": cold_s,
               "throughput_ratio": two["frames_per_s"] / one["frames_per_s"]}
    print(json.dumps(summary, indent=1))
    print()
    if cold_s is not None:
        print(f"cold start (scene pack into the host cache, before the timed runs): {cold_s:.2f} s\n")
    else:
        print("cold start: not separated (--no-warm): the 1-worker run's wall time includes it\n")
    print("| workers | wall s | frames/s | sum of window renders s | overhead % (all) | "
          "assembly s | encoding s | rest s | of which idle at the tail s | "
          "farm overhead % (excl. encoding) | same, excl. the idle tail | windows.json span s |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for r in results:
        print(f"| {r['workers']} | {r['wall_s']:.2f} | {r['frames_per_s']:.3f} | {r['render_s']:.2f} | "
              f"{r['overhead_pct']:.1f} | {r['assembly_s']:.2f} | {r['encode_s']:.2f} | {r['rest_s']:.2f} | "
              f"{r['tail_idle_s']:.2f} | {r['farm_overhead_pct']:.1f} | {r['farm_overhead_busy_pct']:.1f} | "
              f"{r['windows_span_s']:.2f} |")
    for r in results:
        print(f"\n{r['workers']} worker(s): first window {r['first_window_start_s']:.2f} s after submit; "
              f"gap between frames inside a task {r['gap_within_task_ms']:.1f} ms, "
              f"between tasks {r['gap_between_tasks_ms']:.1f} ms; window render of a task's first frame "
              f"{r['first_frame_of_task_ms']:.1f} ms, of its later frames {r['later_frames_ms']:.1f} ms", end="")
    print(f"\n\nthroughput 2 workers / 1 worker: {summary['throughput_ratio']:.2f}x")
    if args.json:
        args.json.write_text(json.dumps(summary, indent=1))


if __name__ == "__main__":
    main()
