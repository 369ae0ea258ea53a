"""Memory of one farm worker, for sizing containers: what the worker process holds once its
libraries and a scene are loaded, and what a work horse adds to render one window.

For each scene the pack is written (so its size is known) and then opened the way a worker opens
it (memory-mapped); each window size is rendered in a forked child, as a work horse is, and the
child's peak private memory is read from /proc (USS via psutil). Prints one JSON line per case.

    .venv/bin/python bench/worker_memory.py --scenes office:6 office:12 --windows 64 256
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
from pathlib import Path

import psutil

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def mib(n: float) -> float:
    return round(n / 2**20, 1)


def horse(loaded, spec_kwargs: dict, window: int) -> dict:
    """Render one window over two frames in a forked child; report its peak private memory."""
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:
        os.close(r)
        from worker.planner import plan_job
        from worker.spec import JobSpec
        from worker.windows import render_window_frames

        spec = JobSpec(**spec_kwargs, window=window)
        plan = plan_job(spec, workers=1)
        me = psutil.Process()
        peak = [me.memory_full_info().uss]
        parts = []
        for part in render_window_frames(loaded, spec, plan, plan.windows[0], [0, 1], worker="m"):
            parts.append(part)
            peak.append(me.memory_full_info().uss)
        os.write(w, json.dumps({"uss_peak": max(peak), "uss_start": peak[0]}).encode())
        os._exit(0)
    os.close(w)
    data = b""
    while chunk := os.read(r, 65536):
        data += chunk
    os.waitpid(pid, 0)
    return json.loads(data)


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--scenes", nargs="+", default=["office:6", "office:12"])
    ap.add_argument("--windows", nargs="+", type=int, default=[64, 256])
    ap.add_argument("--size", type=int, default=512)
    ap.add_argument("--samples", nargs="+", type=int, default=[1, 16])
    args = ap.parse_args()
    me = psutil.Process()
    from worker.workerproc import preload

    preload()
    import worker.windows  # noqa: F401
    from renderer.pack import core_structures, write_pack
    from renderer.scenes import load_scene_spec
    from worker.scenes import load_scene

    base = me.memory_full_info()
    print(json.dumps({"worker_libraries_rss_mib": mib(base.rss), "uss_mib": mib(base.uss)}))
    with tempfile.TemporaryDirectory() as tmp:
        for ref in args.scenes:
            scene = load_scene_spec(ref)
            blob = core_structures(scene.to_core())  # as worker/scenes.py packs it: tiling's too
            pack = Path(tmp) / f"{ref.replace(':', '-')}.hvpack"
            write_pack(scene, pack, blob)
            del scene, blob
            before = me.memory_full_info()
            loaded = load_scene(str(pack), None, tmp)
            after = me.memory_full_info()
            for window in args.windows:
                for samples in args.samples:
                    spec = {
                        "scene": str(pack),
                        "frames": (0, 1),
                        "width": args.size,
                        "height": args.size,
                        "samples": samples,
                    }
                    h = horse(loaded, spec, window)
                    print(
                        json.dumps(
                            {
                                "scene": ref,
                                "pack_mib": mib(pack.stat().st_size),
                                "worker_rss_with_scene_mib": mib(after.rss),
                                "scene_load_uss_mib": mib(after.uss - before.uss),
                                "window": window,
                                "samples": samples,
                                "horse_private_peak_mib": mib(h["uss_peak"]),
                                "horse_private_added_mib": mib(h["uss_peak"] - h["uss_start"]),
                            }
                        ),
                        flush=True,
                    )
            del loaded
    return 0


if __name__ == "__main__":
    sys.exit(main())
