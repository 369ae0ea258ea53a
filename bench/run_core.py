"""Core benchmark (issue 2): the seed's office at N = 33, 512 x 512, point sampled.

Prints the figures and writes them, with the command that made them, into docs/benchmarks.md
(between the core markers); --quick only prints. Every ratio compares runs made side by side in this one process.

    .venv/bin/python bench/run_core.py [--n 33] [--frames 48] [--zbuffer-frames 2] [--quick]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from renderer.camera_path import camera_at, parse_camera_path
from renderer.render import RenderOptions, render_frame, render_window, window_grid
from renderer.scenes.office import (
    corridor_camera,
    office_flat_scene,
    office_scene,
    walkthrough_path,
)

ROOT = Path(__file__).resolve().parent.parent
SIZE = 512


def peak_rss_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def timed(fn):
    t = time.perf_counter()
    out = fn()
    return out, (time.perf_counter() - t) * 1000


def walkthrough(core, cams, temporal: bool):
    opts = RenderOptions(algorithm="hzb", temporal=temporal)
    prev, times, stats = None, [], []
    for cam in cams:
        r, ms = timed(lambda cam=cam, prev=prev: render_frame(core, cam, opts, previous=prev))
        prev = r.visible
        times.append(ms)
        stats.append(r.stats)
    return times, stats


def depth_complexity(core, cam):
    naive = render_frame(core, cam, RenderOptions(algorithm="zbuffer", cull_backfaces=False))
    hzb = render_frame(core, cam, RenderOptions(algorithm="hzb", temporal=False))
    nopyr = render_frame(core, cam, RenderOptions(algorithm="hzb", temporal=False, use_pyramid=False))
    return {
        "naive": float(naive.work["polygon"].mean()),
        "hzb_pyramid_tests": float(hzb.work["pyramid"].mean()),
        "hzb_polygon_tiling": float(hzb.work["polygon"].mean()),
        "hzb_total": float(hzb.work["pyramid"].mean() + hzb.work["polygon"].mean()),
        "nopyramid_cube_tiling": float(nopyr.work["cube"].mean()),
        "nopyramid_polygon_tiling": float(nopyr.work["polygon"].mean()),
        "nopyramid_total": float(nopyr.work["cube"].mean() + nopyr.work["polygon"].mean()),
    }


def window_curve(core, cam, sizes, sample_cap: int):
    """Total ms to render all windows of a frame, per window width (seed Figure 10)."""
    opts = RenderOptions(algorithm="hzb", temporal=False)
    out = {}
    rng = np.random.default_rng(0)
    for size in sizes:
        windows = window_grid(SIZE, SIZE, size)
        chosen = windows if len(windows) <= sample_cap else [windows[i] for i in rng.choice(len(windows), sample_cap, replace=False)]
        t = time.perf_counter()
        for w in chosen:
            render_window(core, cam, w, opts)
        ms = (time.perf_counter() - t) * 1000 * len(windows) / len(chosen)
        out[size] = {"total_ms": ms, "windows": len(windows), "measured": len(chosen)}
        print(f"  window {size:4d}: {ms:9.1f} ms for {len(windows)} windows"
              + ("" if len(chosen) == len(windows) else f" (extrapolated from {len(chosen)})"), flush=True)
    return out


def mitsuba_peer(spec: str) -> dict | None:
    llvm = next((p for p in ("/usr/lib/x86_64-linux-gnu/libLLVM-19.so", "/usr/lib/llvm-19/lib/libLLVM.so")
                 if os.path.exists(p)), None)
    env = dict(os.environ, DRJIT_LIBLLVM_PATH=llvm or "")
    try:
        out = subprocess.run([sys.executable, str(ROOT / "bench" / "mitsuba_peer.py"), spec, str(SIZE), "1"],
                             capture_output=True, text=True, env=env, timeout=900, check=True)
        return json.loads(out.stdout.strip().splitlines()[-1])
    except (subprocess.SubprocessError, json.JSONDecodeError, IndexError) as exc:
        print(f"  mitsuba not measured: {exc}", flush=True)
        return None


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=33)
    ap.add_argument("--frames", type=int, default=48)
    ap.add_argument("--zbuffer-frames", type=int, default=2)
    ap.add_argument("--flat-n", type=int, default=7)
    ap.add_argument("--quick", action="store_true",
                    help="small run for a smoke test: prints only (docs/ keeps the real figures)")
    args = ap.parse_args()
    if args.quick:
        args.n, args.frames, args.zbuffer_frames, args.flat_n = 4, 4, 1, 2
    command = "python bench/run_core.py " + " ".join(sys.argv[1:])
    res: dict = {"command": command, "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores"}

    print(f"office:{args.n}", flush=True)
    scene, ms = timed(lambda: office_scene(args.n))
    core, build_ms = timed(lambda: scene.to_core())
    res["scene"] = {"n": args.n, "triangles": scene.triangle_count, "instances": scene.instance_count,
                    "module_triangles": scene.prototypes[0].triangle_count, "generate_ms": ms,
                    "build": core.build_info, "build_wall_ms": build_ms}
    path = parse_camera_path(walkthrough_path(args.n, frames=args.frames))
    cams = [camera_at(path, f, SIZE, SIZE) for f in path.frame_range()]

    print("walk-through, hzb and temporal coherence", flush=True)
    hzb_ms, hzb_stats = walkthrough(core, cams, temporal=False)
    tc_ms, _ = walkthrough(core, cams, temporal=True)
    res["hzb_ms"] = hzb_ms
    res["temporal_ms"] = tc_ms
    print(f"  hzb median {statistics.median(hzb_ms):.1f} ms, max {max(hzb_ms):.1f}; "
          f"temporal median {statistics.median(tc_ms[1:]):.1f} ms", flush=True)

    print("zbuffer on sampled frames (side by side with hzb)", flush=True)
    picks = np.linspace(0, len(cams) - 1, args.zbuffer_frames).astype(int)
    ratios = []
    for f in picks:
        zb, zb_ms = timed(lambda f=f: render_frame(core, cams[f], RenderOptions(algorithm="zbuffer")))
        hz, hz_ms = timed(lambda f=f: render_frame(core, cams[f], RenderOptions(algorithm="hzb", temporal=False)))
        assert np.array_equal(zb.rgba, hz.rgba), "hzb must reproduce the z-buffer image"
        ratios.append({"frame": int(f), "zbuffer_ms": zb_ms, "hzb_ms": hz_ms, "ratio": zb_ms / hz_ms,
                       "prims_in_frustum": zb.stats["prims_in_frustum"], "hzb_prims_tiled": hz.stats["prims_tiled"]})
        print(f"  frame {f}: zbuffer {zb_ms:.0f} ms, hzb {hz_ms:.1f} ms, ratio {zb_ms / hz_ms:.0f}x", flush=True)
    res["zbuffer_vs_hzb"] = ratios

    print("depth complexity (seed Figure 8)", flush=True)
    res["depth_complexity"] = depth_complexity(core, cams[0])
    print("  " + json.dumps({k: round(v, 3) for k, v in res["depth_complexity"].items()}), flush=True)
    res["frame0_stats"] = hzb_stats[0]

    print("window-size curve (seed Figure 10)", flush=True)
    sizes = [512, 256, 128, 64, 32, 16, 8, 4, 2, 1]
    res["window_curve"] = window_curve(core, cams[0], sizes, sample_cap=4096 if not args.quick else 256)
    res["peak_rss_mib_after_office"] = peak_rss_mib()

    print(f"peer: office-flat:{args.flat_n}, corridor camera, depth only, 1 sample", flush=True)
    flat = office_flat_scene(args.flat_n)
    flat_core = flat.to_core()
    cam = camera_at(parse_camera_path(corridor_camera(args.flat_n)), 0, SIZE, SIZE)
    render_frame(flat_core, cam, RenderOptions(), window=128, threads=2)  # warm
    both = []
    for _ in range(5):
        _, ms2 = timed(lambda flat_core=flat_core: render_frame(flat_core, cam, RenderOptions(temporal=False), window=128, threads=2))
        both.append(ms2)
    one = []
    for _ in range(3):
        _, ms1 = timed(lambda flat_core=flat_core: render_frame(flat_core, cam, RenderOptions(temporal=False)))
        one.append(ms1)
    res["flat"] = {"triangles": flat.triangle_count, "hzb_two_cores_ms": statistics.median(both),
                   "hzb_one_core_ms": statistics.median(one), "build_seconds": flat_core.build_info["build_seconds"]}
    del flat, flat_core
    res["mitsuba"] = mitsuba_peer(f"office-flat:{args.flat_n}")
    print(f"  hzb both cores {res['flat']['hzb_two_cores_ms']:.1f} ms, one core {res['flat']['hzb_one_core_ms']:.1f} ms;"
          f" mitsuba {res['mitsuba']['ms'] if res['mitsuba'] else 'n/a'}", flush=True)
    res["peak_rss_mib"] = peak_rss_mib()

    if args.quick:
        print(json.dumps(res, indent=1, default=float))
        return
    (ROOT / "docs").mkdir(exist_ok=True)
    (ROOT / "docs" / "bench-core.json").write_text(json.dumps(res, indent=1, default=float))
    write_markdown(res)


def write_markdown(res: dict) -> None:
    s, dc, wc = res["scene"], res["depth_complexity"], res["window_curve"]
    med = statistics.median
    lines = [
        "<!-- core:begin -->",
        "## Core: hierarchical z-buffer on the office (issue 2)",
        "",
        f"Command: `{res['command']}` on this machine ({res['machine']}). 512 x 512, point sampled,",
        "one core unless said; all figures from the same run.",
        "",
        (f"- Scene: office:{round(s['instances'] ** (1 / 3))}, {s['triangles']:,} triangles = {s['module_triangles']:,}-triangle module x "
        f"{s['instances']:,} instances. Octree build {s['build']['build_seconds'] * 1000:.1f} ms, "
        f"{s['build']['nodes']} nodes, {s['build']['bytes'] / 1024:.0f} KiB, {s['build']['items_per_leaf']:.1f} primitives per leaf, "
        f"{s['build']['refs_per_primitive']:.2f} nodes per primitive (seed: 31.3 and 1.9)."),
        (f"- Peak RSS after office:{res['scene']['n']} and all its frames: {res['peak_rss_mib_after_office']:.0f} MiB (target < 2 GiB). The whole process"
        f" peaked at {res['peak_rss_mib']:.0f} MiB later, building office-flat:7 (5.2M triangles in one mesh); tiling's BSP trees are not built for hzb (they are built on a first tiling render)."),
        (f"- hzb per frame over the {len(res['hzb_ms'])}-frame walk-through: median {med(res['hzb_ms']):.1f} ms, max {max(res['hzb_ms']):.1f} ms"
        f" (target < 150 ms). Temporal coherence (frames 1..): median {med(res['temporal_ms'][1:]):.1f} ms."),
        "",
        "| frame | zbuffer ms | hzb ms | ratio | primitives in frustum | hzb primitives tiled |",
        "|---|---|---|---|---|---|",
    ]
    for r in res["zbuffer_vs_hzb"]:
        lines.append(f"| {r['frame']} | {r['zbuffer_ms']:.0f} | {r['hzb_ms']:.1f} | {r['ratio']:.0f}x | {r['prims_in_frustum']:,} | {r['hzb_prims_tiled']:,} |")
    lines += [
        "",
        "Depth complexity of frame 0 (seed Figure 8, per pixel):",
        "",
        "| measure | hiviz | seed |",
        "|---|---|---|",
        f"| naive z-buffer (all polygons, no back-face culling) | {dc['naive']:.2f} | 83.7 |",
        f"| hzb: z-pyramid tests | {dc['hzb_pyramid_tests']:.2f} | 0.45 |",
        f"| hzb: polygon tiling | {dc['hzb_polygon_tiling']:.2f} | 2.51 |",
        f"| hzb: total | {dc['hzb_total']:.2f} | 2.96 |",
        f"| without pyramid: cube-face tiling | {dc['nopyramid_cube_tiling']:.2f} | 25.6 |",
        f"| without pyramid: polygon tiling | {dc['nopyramid_polygon_tiling']:.2f} | 3.6 |",
        f"| without pyramid: total | {dc['nopyramid_total']:.2f} | 29.2 |",
        "",
        "Window-size curve (seed Figure 10): total time for all windows of frame 0.",
        "",
        "| window | windows | total ms | vs whole frame |",
        "|---|---|---|---|",
    ]
    whole = wc[512]["total_ms"] if 512 in wc else wc["512"]["total_ms"]
    for size, v in wc.items():
        note = "" if v["measured"] == v["windows"] else f" (extrapolated from {v['measured']})"
        lines.append(f"| {size} | {v['windows']} | {v['total_ms']:.0f}{note} | {v['total_ms'] / whole:.2f}x |")
    f, m = res["flat"], res["mitsuba"]
    lines += [
        "",
        f"Peer: office-flat ({f['triangles']:,} triangles in one mesh, no instancing), corridor camera, depth only, 1 sample:",
        f"hzb {f['hzb_two_cores_ms']:.1f} ms with both cores (128-pixel windows on 2 threads), {f['hzb_one_core_ms']:.1f} ms on one;"
        + (f" Mitsuba 3 llvm_ad_rgb {m['ms']:.1f} ms (both cores, median of 5 after a compile run)." if m else " Mitsuba not measured."),
        "<!-- core:end -->",
    ]
    md = ROOT / "docs" / "benchmarks.md"
    text = md.read_text() if md.exists() else "# Benchmarks\n\n"
    block = "\n".join(lines) + "\n"
    if "<!-- core:begin -->" in text:
        head, rest = text.split("<!-- core:begin -->", 1)
        tail = rest.split("<!-- core:end -->", 1)[1].lstrip("\n")
        text = head + block + tail
    else:
        text = text.rstrip("\n") + "\n\n" + block
    md.write_text(text)
    print("\n".join(lines))


if __name__ == "__main__":
    main()
