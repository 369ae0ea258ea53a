"""Open a 10M-triangle scene pack: time and resident memory, against building the scene.

    .venv/bin/python bench/pack_open.py [--triangles 10000000] [--out /tmp/bench.pack]

Writes the pack once (building its octrees with the core), then, in a fresh child process so
nothing is cached in the interpreter, measures: open_pack() wall time and RSS growth, then
to_core(octrees=blob) time, RSS growth and private (USS) growth, then the RSS after touching
every page. RSS counts the pack's page-cache pages that a process has touched; USS counts only
pages private to it. `pack_pages_resident_mb` is the pack mapping's own resident pages (page
cache, shared by every process mapping the pack); `copies_mb` is the rest of the growth, i.e.
memory the process allocated itself while opening (what is not shared).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))


def grid_scene(triangles: int):
    """A wavy height field of about `triangles` triangles (one prototype, one instance)."""
    from renderer.scene import single_mesh_scene

    side = int(np.sqrt(triangles / 2)) + 1
    x, z = np.meshgrid(np.linspace(-50, 50, side, dtype=np.float32),
                       np.linspace(-50, 50, side, dtype=np.float32))
    y = np.sin(x * 0.3) * np.cos(z * 0.2) * 3
    positions = np.stack([x, y, z], axis=-1).reshape(-1, 3)
    i = np.arange(side - 1)
    a = (i[:, None] * side + i[None, :]).reshape(-1).astype(np.uint32)
    quads = np.stack([a, a + side, a + 1, a + 1, a + side, a + side + 1], axis=1)
    return single_mesh_scene(positions, quads.reshape(-1, 3), name=f"grid{side}")


def measure(path: str) -> dict:
    import psutil

    from renderer.pack import open_pack

    proc = psutil.Process()
    uss0 = proc.memory_full_info().uss  # private pages only: shared page-cache pages excluded
    rss0 = proc.memory_info().rss
    t0 = time.perf_counter()
    scene, blob = open_pack(path)
    t1 = time.perf_counter()
    rss1 = proc.memory_info().rss
    core = scene.to_core(octrees=blob)
    t2 = time.perf_counter()
    rss2 = proc.memory_info().rss
    uss2 = proc.memory_full_info().uss
    pack_rss = sum(m.rss for m in proc.memory_maps() if m.path == os.path.realpath(path))
    touched = sum(float(p.positions.sum()) + int(p.indices[:, 0].sum()) for p in scene.prototypes)
    rss3 = proc.memory_info().rss
    del core
    return {"open_ms": (t1 - t0) * 1e3, "open_rss_mb": (rss1 - rss0) / 2**20,
            "to_core_ms": (t2 - t1) * 1e3, "to_core_rss_mb": (rss2 - rss1) / 2**20,
            "to_core_private_mb": (uss2 - uss0) / 2**20,
            "pack_pages_resident_mb": pack_rss / 2**20,
            "copies_mb": (rss2 - rss0 - pack_rss) / 2**20,
            "touched_rss_mb": (rss3 - rss0) / 2**20, "checksum": touched}


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--triangles", type=int, default=10_000_000)
    parser.add_argument("--out", default="/tmp/hiviz-bench-10m.pack")
    parser.add_argument("--measure", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.measure:
        print(json.dumps(measure(args.measure)))
        return
    from renderer.pack import write_pack

    scene = grid_scene(args.triangles)
    t0 = time.perf_counter()
    core = scene.to_core()
    build = time.perf_counter() - t0
    blob = core.octree_blob()
    write_pack(scene, args.out, octree_blob=blob)
    del core
    runs = [json.loads(subprocess.check_output([sys.executable, __file__, "--measure", args.out]))
            for _ in range(3)]
    best = {k: min(r[k] for r in runs) for k in runs[0] if k != "checksum"}
    print(json.dumps({"triangles": scene.triangle_count, "pack_mb": os.path.getsize(args.out) / 2**20,
                      "octree_mb": blob.nbytes / 2**20, "build_octrees_s": build,
                      "runs": runs, "best": best}, indent=1))


if __name__ == "__main__":
    main()
