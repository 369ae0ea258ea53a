"""Horizontal scaling across hosts: the same job on one and on two worker hosts.

The hosts are network namespaces on a private bridge (tests/deploy/netns.py): Redis and a moto S3
server on one, the client on another, one `hiviz worker` process on each worker host. Reports the
throughput ratio, queue wait (RQ enqueued -> started, per task), worker idle gaps between tasks,
and the spread of per-window render times. Needs root.

    sudo .venv/bin/python bench/multihost.py            # writes docs/bench-deploy.json
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import itertools

from tests.deploy.multihost import MultiHostFarm
from worker.spec import JobSpec


def pct(values: list[float], q: float) -> float:
    values = sorted(values)
    return values[min(len(values) - 1, round(q * (len(values) - 1)))] if values else 0.0


def run(spec: JobSpec, hosts: int, storage: str, workdir: Path) -> dict:
    extra = {}
    if storage == "file":
        shared = workdir / "shared"  # one folder all hosts see, as an NFS mount would be
        shared.mkdir(parents=True)
        extra = {"HIVIZ_STORAGE_URL": shared.as_uri(), "HIVIZ_STORAGE_OPTIONS": "{}"}
    farm = MultiHostFarm.start(workdir / "lab", extra)
    try:
        names = [f"host{chr(ord('a') + i)}" for i in range(hosts)]
        for name in names:
            farm.add_worker_host(name)
        want = {f"{n}-w1" for n in names}
        deadline = time.monotonic() + 90
        while set(farm.live_workers()) != want:
            if time.monotonic() > deadline:
                raise RuntimeError(f"workers did not come up\n{farm.lab.logs()}")
            time.sleep(0.5)
        out = workdir / "out"
        proc = farm.submit(spec.model_dump_json(), out, timeout=3600, planned_workers=hosts)
        final = None
        for line in proc.stdout:
            record = json.loads(line)
            if "done" in record:
                final = record
        proc.wait(60)
        if not final or final["state"] != "finished":
            raise RuntimeError(f"job did not finish: {final}\n{farm.lab.logs()}")
    finally:
        farm.close()
    windows = json.loads((out / "windows.json").read_text())["windows"]
    ms = [w["render_ms"] for w in windows]
    by_worker = defaultdict(list)
    for w in windows:
        by_worker[w["worker"]].append(w["render_ms"])
    tasks = final["tasks"]
    waits = [t["started_at"] - t["enqueued_at"] for t in tasks]
    gaps = []  # a worker's idle time between the end of one task and the start of its next
    per_worker = defaultdict(list)
    for t in tasks:
        per_worker[t["worker"]].append((t["started_at"], t["ended_at"]))
    for spans in per_worker.values():
        spans.sort()
        gaps += [b[0] - a[1] for a, b in itertools.pairwise(spans) if b[0] >= a[1]]
    busy = sum(t["ended_at"] - t["started_at"] for t in tasks)
    return {
        "hosts": hosts,
        "wall_s": round(final["elapsed"], 2),
        "frames_per_s": round(len(spec.frame_list()) / final["elapsed"], 4),
        "tasks": len(tasks),
        "task_busy_s": round(busy, 2),
        "render_s": round(sum(ms) / 1000, 2),
        "queue_wait_s": {
            "median": round(statistics.median(waits), 3),
            "p95": round(pct(waits, 0.95), 3),
            "max": round(max(waits), 3),
        },
        "worker_idle_gap_s": {
            "median": round(statistics.median(gaps), 3) if gaps else 0.0,
            "p95": round(pct(gaps, 0.95), 3) if gaps else 0.0,
        },
        "window_ms": {
            "min": round(min(ms), 2),
            "median": round(statistics.median(ms), 2),
            "p95": round(pct(ms, 0.95), 2),
            "max": round(max(ms), 2),
            "cv": round(statistics.pstdev(ms) / statistics.mean(ms), 3),
        },
        "window_ms_median_by_worker": {
            k: round(statistics.median(v), 2) for k, v in sorted(by_worker.items())
        },
        "windows_by_worker": {k: len(v) for k, v in sorted(by_worker.items())},
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default="office:12")
    ap.add_argument("--size", type=int, default=256)
    ap.add_argument("--algorithm", default="zbuffer")
    ap.add_argument("--samples", type=int, default=4)
    ap.add_argument("--window", type=int, default=64)
    ap.add_argument("--chunk", type=int, default=8)
    ap.add_argument("--frames", type=int, default=48)
    ap.add_argument("--storage", choices=("s3", "file"), default="s3")
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "bench-deploy.json")
    args = ap.parse_args()
    spec = JobSpec(
        scene=args.scene,
        frames=(0, args.frames - 1),
        width=args.size,
        height=args.size,
        algorithm=args.algorithm,
        samples=args.samples,
        window=args.window,
        chunk=args.chunk,
    )
    runs = []
    for hosts in (1, 2):
        with tempfile.TemporaryDirectory(prefix="hiviz-bench-") as tmp:
            result = run(spec, hosts, args.storage, Path(tmp))
        print(json.dumps(result), flush=True)
        runs.append(result)
    report = {
        "spec": spec.to_json(),
        "storage": args.storage,
        "runs": runs,
        "throughput_ratio": round(runs[1]["frames_per_s"] / runs[0]["frames_per_s"], 3),
        "command": " ".join(["bench/multihost.py", *sys.argv[1:]]),
    }
    args.out.write_text(json.dumps(report, indent=1) + "\n")
    print(f"throughput ratio 2 hosts / 1 host: {report['throughput_ratio']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
