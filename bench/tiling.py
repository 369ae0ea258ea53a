"""Benchmark of hierarchical polygon tiling (seed, second paper, section 9; issue 3).

Parts (--parts, comma separated, default all):
- cube: the color cube of Figure 5, 192 presorted front-facing squares (384 triangles), tiled on a
  4096 x 4096 grid into a box-filtered 512 x 512 image, against the z-buffer and the painter's
  algorithm at the same 64 jittered samples; cells of the coverage pyramid visited per pixel.
- tower: the 408-story shell-less tower (tower:408, ~167M quads instanced), exterior camera:
  tiling at 64 samples (box, cosine hump) and point sampled against hzb at 64 and 1 samples.
- modeling: the tower's module as built against variants with 12-sided columns and with its
  parts standing on the floor (not sunk into the slab): tiling 64 and hzb 64, interior and exterior.
- office: the office block (office:N, one 15K-triangle module instanced N^3 times), corridor view,
  the same runs.
- peer: office-flat:7 (one 5M-triangle mesh), corridor camera, both cores: tiling 64 (box) and 1
  sample against Mitsuba 3 (llvm_ad_rgb, depth integrator) at 64 and 1 spp, in this one run.
  Mitsuba is the `bench` extra: `.venv/bin/python -m pip install -e '.[bench]'` (and Debian's
  libllvm19 for its LLVM backend).

Prints the figures and writes each part's section into docs/benchmarks-tiling.md (a part run
alone replaces its own section and keeps the others), with the command that made it.

    .venv/bin/python bench/tiling.py                       # everything, full size
    .venv/bin/python bench/tiling.py --parts cube,peer     # some parts
    .venv/bin/python bench/tiling.py --quick               # small and fast, prints only
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import statistics
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from renderer.camera import Camera
from renderer.camera_path import camera_at, parse_camera_path
from renderer.render import RenderOptions, WindowResult, render_frame, stitch, window_grid
from renderer.scene import single_mesh_scene

ROOT = Path(__file__).resolve().parents[1]
PARTS = ("cube", "tower", "modeling", "office", "peer")
DOC = ROOT / "docs" / "benchmarks-tiling.md"


@dataclass
class Settings:
    size: int = 512
    repeat: int = 3
    threads: int = 1  # for cube, tower and office; peer always uses both cores
    office: int = 33
    tower: int = 408
    flat: int = 7


def color_cube(squares_per_side: int = 8):
    """The three faces of the unit cube facing (1, 1, 1), each cut into 8 x 8 colored squares."""
    pos, idx, mats, colors = [], [], [], []
    n = squares_per_side
    for axis in range(3):
        u, v = (axis + 1) % 3, (axis + 2) % 3
        for i in range(n):
            for j in range(n):
                corners = []
                for du, dv in ((0, 0), (1, 0), (1, 1), (0, 1)):
                    p = [0.0, 0.0, 0.0]
                    p[axis] = 1.0
                    p[u], p[v] = (i + du) / n, (j + dv) / n
                    corners.append(p)
                c = np.mean(corners, axis=0)
                colors.append(c)  # the RGB cube: color = position
                base = len(pos)
                pos.extend(corners)
                # Counter-clockwise seen from outside (+axis): u x v = axis.
                idx.extend([[base, base + 1, base + 2], [base, base + 2, base + 3]])
                mats.extend([len(colors) - 1] * 2)
    return single_mesh_scene(np.array(pos, np.float32) - 0.5, np.array(idx, np.uint32),
                             np.array(mats, np.uint32), np.array(colors, np.float32))


# --- measuring -----------------------------------------------------------------------------------

def frame(core, camera: Camera, options: RenderOptions, threads: int, window: int = 64) -> WindowResult:
    """One frame: a single window on one thread, or `window`-pixel windows on `threads` threads."""
    return render_frame(core, camera, options, window=None if threads == 1 else window, threads=threads)


def painter_frame(core, camera: Camera, threads: int, samples: int = 64) -> WindowResult:
    """The painter's-algorithm baseline (renderer/core/src/painter.h), windowed like frame()."""
    from renderer import _core

    cam = camera.to_core()

    def one(rect):
        raw = _core.painter(core, cam, rect, samples=samples)
        return WindowResult(rect, raw["rgba"], raw["z"], raw["prim_id"], raw["instance_id"],
                            dict(raw["work"]), dict(raw["stats"]))

    if threads == 1:
        return one((0, 0, camera.width, camera.height))
    with ThreadPoolExecutor(max_workers=threads) as pool:
        parts = list(pool.map(one, window_grid(camera.width, camera.height, 64)))
    return stitch(camera.width, camera.height, parts)


def timed(run, repeat: int) -> tuple[float, float, WindowResult]:
    """(best, median) seconds over `repeat` runs, and the last result."""
    times, result = [], None
    for _ in range(repeat):
        t = time.perf_counter()
        result = run()
        times.append(time.perf_counter() - t)
    return min(times), statistics.median(times), result


def cells_per_pixel(result: WindowResult, pixels: int) -> tuple[float, float, float, float]:
    s = result.stats
    cube, poly = s["cells_visited_cube"] / pixels, s["cells_visited_polygon"] / pixels
    return cube, poly, cube + poly, s["cells_visited_path"] / pixels


def pyramid_bits(result: WindowResult) -> float:
    return 8 * result.stats["coverage_pyramid_bytes"] / result.stats["samples"]


def speedup(slow: float, fast: float) -> str:
    """How much faster `fast` took than `slow` ("2.0x faster", or "1.5x slower")."""
    return f"{slow / fast:.1f}x faster" if slow >= fast else f"{fast / slow:.1f}x slower"


def diff_summary(a: WindowResult, b: WindowResult) -> str:
    d = np.abs(a.rgba.astype(np.float64) - b.rgba)
    return (f"{(d <= 2 / 255).mean() * 100:.3f}% of pixel channels within 2/255, "
            f"mean {d.mean() * 255:.4f}/255")


def build_core(scene):
    """The compiled scene with tiling's structures built: (core, octree seconds, tiling seconds).

    The core builds tiling's octrees of BSP trees on first use; built here, they are timed apart
    and stay out of the first tiling frame.
    """
    t = time.perf_counter()
    core = scene.to_core()
    t_octrees = time.perf_counter() - t
    t = time.perf_counter()
    _ = core.tiling_info  # reading it builds them
    return core, t_octrees, time.perf_counter() - t


def scene_camera(scene, name: str, size: int) -> Camera:
    return camera_at(parse_camera_path(scene.cameras[name]), 0, size, size)


# --- parts ---------------------------------------------------------------------------------------

def cube_part(cfg: Settings, say) -> None:
    S, rep, th = cfg.size, cfg.repeat, cfg.threads
    cube = color_cube().to_core()
    cam = Camera.look_at((2.2, 2.0, 2.4), (0, 0, 0), fov_y=40, near=0.1, far=20, width=S, height=S)
    frame(cube, cam, RenderOptions(algorithm="tiling", samples=64), th)  # tables, first touch
    t_tile, _, tile = timed(lambda: frame(cube, cam, RenderOptions(algorithm="tiling", samples=64), th), rep)
    t_cos, _, _ = timed(lambda: frame(cube, cam, RenderOptions(algorithm="tiling", samples=64,
                                                               filter="cosine"), th), rep)
    t_zb, _, zb = timed(lambda: frame(cube, cam, RenderOptions(algorithm="zbuffer", samples=64), th), rep)
    t_pa, _, pa = timed(lambda: painter_frame(cube, cam, th), rep)
    t_pt, _, _ = timed(lambda: frame(cube, cam, RenderOptions(algorithm="tiling", samples=1), th), rep)
    t_zb1, _, _ = timed(lambda: frame(cube, cam, RenderOptions(algorithm="zbuffer", samples=1), th), rep)
    cc, cp, ct, path = cells_per_pixel(tile, S * S)
    say(f"## Color cube (seed Figure 5): 192 squares (384 triangles), {S} x {S}, 8 x 8 samples")
    say()
    say("| renderer | time (ms) | seed (75 MHz R8000) |")
    say("|---|---|---|")
    say(f"| tiling, 64 samples, box | {t_tile * 1e3:.1f} | .357 s at 4096^2 |")
    say(f"| tiling, 64 samples, cosine hump | {t_cos * 1e3:.1f} | |")
    say(f"| zbuffer, 64 samples (8 x 8 supersampled) | {t_zb * 1e3:.1f} | |")
    say(f"| painter's algorithm, 64 samples (same grid), box | {t_pa * 1e3:.1f} | 1.91 s at 2048^2 |")
    say(f"| tiling, point sampled | {t_pt * 1e3:.1f} | .087 s |")
    say(f"| zbuffer, 1 sample | {t_zb1 * 1e3:.1f} | |")
    say()
    say(f"- tiling / zbuffer at 64 samples: {speedup(t_zb, t_tile)}")
    say(f"- tiling / painter's at 64 samples: {speedup(t_pa, t_tile)} (seed: 5.3x, with painter's "
        "on a quarter of the samples, 2048^2; here both use the same 4096^2 jittered samples)")
    say(f"- painter's: {pa.stats['prims_tiled']:,} primitives sorted back to front and painted, "
        f"{pa.stats['samples_traversed'] / (S * S):.1f} sample writes per pixel; image vs zbuffer 64: "
        f"{diff_summary(pa, zb)}")
    say(f"- pyramid cells visited per pixel: {ct:.3f} (cubes {cc:.3f}, polygons {cp:.3f}; seed .123 "
        f"for quads; here too each square is one face of two triangles, faces.h); ancestors read on the way to enclosing cells: "
        f"{path:.3f} more")
    say(f"- coverage pyramid: {tile.stats['coverage_pyramid_bytes']} bytes, {pyramid_bits(tile):.3f} "
        "bits per sample")
    say(f"- tiling image vs zbuffer 64: {diff_summary(tile, zb)}")
    say()


def instanced_part(cfg: Settings, say, spec: str, views: list[tuple[str, str]], walk: str | None = None) -> None:
    """For each (camera, title): tiling 64 (box, cosine), point sampled, hzb 64 and 1 on that view;
    then tiling 64 (box) along the camera path `walk`, if given."""
    from renderer.scenes import load_scene_spec

    t = time.perf_counter()
    scene = load_scene_spec(spec)
    t_load = time.perf_counter() - t
    core, t_octrees, t_tiling = build_core(scene)
    info = core.tiling_info
    for camera_name, title in views:
        say(f"## {title}: {spec}, {scene.triangle_count:,} triangles ({scene.triangle_count / 2e6:,.1f}M "
            f"quads), {scene.instance_count:,} instances, {camera_name} camera, {cfg.size} x {cfg.size}")
        say()
        say(f"Scene load {t_load:.1f} s; core build: octrees {t_octrees:.2f} s, then tiling's octrees of "
            f"BSP trees and instance order {t_tiling:.2f} s: {info['fragments']:,} BSP fragments from one "
            f"{scene.prototypes[0].triangle_count:,}-triangle module ({core.build_info['faces']:,} faces), "
            f"{info['cuts']:,} cuts, "
            f"{info['conflict_groups']} conflict groups, {info['bytes'] / 1e6:.1f} MB.")
        say()
        view_runs(cfg, say, core, scene_camera(scene, camera_name, cfg.size))
    if walk:
        walk_runs(cfg, say, core, scene, walk)


def walk_cells(cfg: Settings, core, scene, walk: str, step: int) -> tuple[list[float], list[float], tuple[int, int]]:
    """Cells per pixel and seconds of tiling 64 (box), one run each, on every `step`-th frame of
    camera path `walk`; and the path's frame range."""
    S = cfg.size
    path = parse_camera_path(scene.cameras[walk])
    first, last = path.frames
    opts = RenderOptions(algorithm="tiling", samples=64)
    cells, times = [], []
    for f in range(first, last + 1, step):
        cam = camera_at(path, f, S, S)
        dt, _, r = timed(lambda cam=cam: frame(core, cam, opts, cfg.threads), 1)
        cells.append(cells_per_pixel(r, S * S)[2])
        times.append(dt)
    return cells, times, (first, last)


def walk_runs(cfg: Settings, say, core, scene, walk: str, step: int = 3) -> None:
    """Tiling 64 (box) along a camera path: the issue names no view, and a user renders the
    whole animation."""
    cells, times, (first, last) = walk_cells(cfg, core, scene, walk, step)
    say(f"Along the `{walk}` camera path, one frame in {step} of frames {first}-{last} ({len(cells)} frames), "
        f"tiling 64 (box), one run each: cells visited per pixel mean {statistics.mean(cells):.2f} "
        f"(from {min(cells):.2f} to {max(cells):.2f}; issue target: at most 1.2), "
        f"time mean {statistics.mean(times) * 1e3:.0f} ms (from {min(times) * 1e3:.0f} to {max(times) * 1e3:.0f}).")
    say()


def view_runs(cfg: Settings, say, core, cam: Camera) -> None:
    S, th = cfg.size, cfg.threads
    runs = [("tiling, 64 samples, box", RenderOptions(algorithm="tiling", samples=64)),
            ("tiling, 64 samples, cosine hump", RenderOptions(algorithm="tiling", samples=64, filter="cosine")),
            ("tiling, point sampled", RenderOptions(algorithm="tiling", samples=1)),
            ("hzb, 64 samples (8 x 8 supersampled)", RenderOptions(algorithm="hzb", samples=64, temporal=False)),
            ("hzb, 1 sample", RenderOptions(algorithm="hzb", samples=1, temporal=False))]
    results = {}
    say("| renderer | time (ms) | cells visited / pixel (cube + polygon) | primitives tiled (tiling: face fragments) | cubes culled (tiling: and BSP subtrees) |")
    say("|---|---|---|---|---|")
    for label, opts in runs:
        # hzb at 64 samples is the slow reference: measured once.
        repeat = 1 if (opts.algorithm == "hzb" and opts.samples == 64) else cfg.repeat
        dt, _, r = timed(lambda opts=opts: frame(core, cam, opts, th), repeat)
        results[label] = (dt, r)
        s = r.stats
        if opts.algorithm == "tiling":
            cc, cp, ct, path = cells_per_pixel(r, S * S)
            cells = f"{ct:.2f} ({cc:.2f} + {cp:.2f}); + {path:.2f} on paths from the root"
        else:
            cells = f"{s['pyramid_cells_visited'] / (S * S):.2f} (z-pyramid)"
        say(f"| {label} | {dt * 1e3:.0f} | {cells} | {s['prims_tiled']:,} | {s['nodes_culled_occlusion']:,} |")
    say()
    t_box, box = results["tiling, 64 samples, box"]
    t_cos, _ = results["tiling, 64 samples, cosine hump"]
    t_h64, h64 = results["hzb, 64 samples (8 x 8 supersampled)"]
    t_pt, _ = results["tiling, point sampled"]
    ct = cells_per_pixel(box, S * S)[2]
    say(f"- tiling 64 (box) vs hzb 64: {speedup(t_h64, t_box)} (issue target: at least 5x)")
    say(f"- cells visited per pixel, tiling 64 box: {ct:.2f} (issue target: at most 1.2; seed 1.10)")
    say(f"- cosine hump / box: {t_cos / t_box:.2f} (seed: 4.42 s / 3.21 s = 1.38)")
    say(f"- 64 samples / point sampled (tiling): {t_box / t_pt:.2f}")
    say(f"- coverage pyramid: {pyramid_bits(box):.3f} bits per sample (issue target: at most 1.2)")
    say(f"- lazy z-buffer: {box.stats['lazy_z_groups']} conflict groups, {box.stats['lazy_z_cells']} cells")
    say(f"- image vs hzb 64: {diff_summary(box, h64)}")
    say()


def tower_part(cfg: Settings, say) -> None:
    # The seed's figures (3.21 s box, 4.42 s cosine, 1.10 cells per pixel) are for its Figure 4, an
    # interior view; its Figure 6 (outside, 765,000 polygons visible) is the stress case.
    instanced_part(cfg, say, f"tower:{cfg.tower}", [
        ("interior", "Tower, interior view (seed Figure 4)"),
        ("exterior", "Tower, exterior view looking up (seed Figure 6; the scene's default camera)")])


def office_part(cfg: Settings, say) -> None:
    instanced_part(cfg, say, f"office:{cfg.office}", [("corridor", "Office block")], walk="walkthrough")
    office_modeling(cfg, say)


def office_modeling(cfg: Settings, say, step: int = 3) -> None:
    """The office module as built against one with 12-sided columns: what its 32-sided columns
    cost hierarchical tiling, on the corridor view and along the walkthrough."""
    from renderer.scenes.office import COLUMN_SEGMENTS, office_scene

    S, n = cfg.size, cfg.office
    opts = RenderOptions(algorithm="tiling", samples=64)
    say(f"### What the office's columns cost: office:{n} with {COLUMN_SEGMENTS}-sided and 12-sided columns, "
        f"{S} x {S}, tiling 64 (box)")
    say()
    say("The module's 16 columns are open tubes of radius 0.15 m at the corridor crossings "
        "(renderer/scenes/office.py); a corridor view looks down a line of them. The benchmark's scene "
        f"stays as built; the other row is `office_scene({n}, column_segments=12)`.")
    say()
    say(f"| columns | triangles per module | corridor: ms, cells / pixel (cube + polygon) "
        f"| walkthrough, one frame in {step}: mean cells / pixel (min - max), mean ms |")
    say("|---|---|---|---|")
    for segments in (COLUMN_SEGMENTS, 12):
        scene = office_scene(n, column_segments=segments)
        core, _, _ = build_core(scene)
        cam = scene_camera(scene, "corridor", S)
        frame(core, cam, opts, cfg.threads)  # first touch
        dt, _, r = timed(lambda core=core, cam=cam: frame(core, cam, opts, cfg.threads), cfg.repeat)
        cc, cp, ct, _ = cells_per_pixel(r, S * S)
        cells, times, _ = walk_cells(cfg, core, scene, "walkthrough", step)
        label = f"{segments}-sided" + (" (as built: the benchmark above)" if segments == COLUMN_SEGMENTS else "")
        say(f"| {label} | {scene.prototypes[0].triangle_count:,} | {dt * 1e3:.0f} ms, "
            f"{ct:.2f} ({cc:.2f} + {cp:.2f}) | {statistics.mean(cells):.2f} ({min(cells):.2f} - {max(cells):.2f}), "
            f"{statistics.mean(times) * 1e3:.0f} ms |")
    say()


def modeling_part(cfg: Settings, say) -> None:
    """The tower's module as built against variants with fewer column sides and with its parts
    standing on the floor: what the scene's modeling costs hierarchical tiling."""
    from renderer.scenes.tower import tower_scene

    S, n = cfg.size, cfg.tower
    variants = [("as built (the benchmark above)", 32, False), ("12-sided columns", 12, False),
                ("parts standing on the floor", 32, True), ("both", 12, True)]
    box, h64 = RenderOptions(algorithm="tiling", samples=64), RenderOptions(algorithm="hzb", samples=64, temporal=False)
    say(f"## What the tower's modeling costs: tower:{n} module variants, {S} x {S}, tiling 64 (box) and hzb 64")
    say()
    say("The module's columns are 32-sided tubes running through the slab, its furniture and partitions "
        "sink 1 to 2 cm into the slab, and books, monitors and desk items 5 mm into shelves and desk tops "
        "(renderer/scenes/office.py: no coplanar overlapping faces). Variants: columns of 12 sides; every "
        "part raised to stand on the floor (`tower_scene(parts_on_floor=True)`; what sinks into shelves and "
        "desks stays); both. The benchmark's scene stays as built; these rows say where its cells per pixel go.")
    say()
    say("| module | triangles | BSP cuts | interior: tiling ms, cells / pixel (cube + polygon), vs hzb 64 "
        "| exterior: tiling ms, cells / pixel, vs hzb 64 |")
    say("|---|---|---|---|---|")
    for label, segments, on_floor in variants:
        scene = tower_scene(n, column_segments=segments, parts_on_floor=on_floor)
        core, _, _ = build_core(scene)
        cells = []
        for view in ("interior", "exterior"):
            cam = scene_camera(scene, view, S)
            frame(core, cam, box, cfg.threads)  # first touch
            t_box, _, r = timed(lambda core=core, cam=cam: frame(core, cam, box, cfg.threads), cfg.repeat)
            t_h64, _, _ = timed(lambda core=core, cam=cam: frame(core, cam, h64, cfg.threads), 1)
            cc, cp, ct, _ = cells_per_pixel(r, S * S)
            cells.append(f"{t_box * 1e3:.0f} ms, {ct:.2f} ({cc:.2f} + {cp:.2f}), {speedup(t_h64, t_box)}")
        say(f"| {label} | {scene.prototypes[0].triangle_count:,} | {core.tiling_info['cuts']:,} | {cells[0]} | {cells[1]} |")
    say()


def _newest_libllvm() -> str | None:
    """The newest LLVM shared library Debian installed (libllvmNN), for Dr.Jit's LLVM backend."""
    import glob

    found = {}
    for path in glob.glob("/usr/lib/*/libLLVM-*.so") + glob.glob("/usr/lib/llvm-*/lib/libLLVM.so"):
        if m := re.search(r"(?:LLVM-|llvm-)(\d+)", path):
            found[int(m[1])] = path
    return found[max(found)] if found else None


def mitsuba(spec: str, size: int, spp: int) -> dict | None:
    """bench/mitsuba_peer.py in a child process (Dr.Jit needs DRJIT_LIBLLVM_PATH before import)."""
    llvm = _newest_libllvm()
    env = dict(os.environ, DRJIT_LIBLLVM_PATH=llvm or "")
    try:
        out = subprocess.run([sys.executable, str(ROOT / "bench" / "mitsuba_peer.py"), spec, str(size), str(spp)],
                             capture_output=True, text=True, env=env, timeout=1800, check=True, cwd=ROOT)
        return json.loads(out.stdout.strip().splitlines()[-1])
    except (subprocess.SubprocessError, json.JSONDecodeError, IndexError) as exc:
        why = (exc.stderr or "").strip().splitlines()[-1:] if isinstance(exc, subprocess.CalledProcessError) else []
        print(f"  mitsuba {spp} spp not measured: {exc} {' '.join(why)}\n"
              f"  (Mitsuba is the `bench` extra: .venv/bin/python -m pip install -e '.[bench]')", flush=True)
        return None


def peer_frames(pack: Path, size: int, n: int, reps: int) -> dict:
    """The peer's tiling frames (64 samples box, and 1 sample) on the office-flat pack, 2 threads.

    256-pixel windows: the fastest on this frame of 64, 128, 160, 192 and 256 (43.8, 36.7, 37.3,
    37.0 and 35.4 ms on 2 threads, 2026-12-15; 128 and 256 tied at 102 ms before the x86-64-v2
    build): fewer windows re-walk the octree's top and re-tile its cubes, and here the four split
    evenly, the two upper ones (the corridor's far end) taking most of the time.
    """
    from renderer.pack import open_pack
    from renderer.scenes.office import corridor_camera

    scene, octrees = open_pack(pack)
    core = scene.to_core(octrees=octrees)
    cam = camera_at(parse_camera_path(corridor_camera(n)), 0, size, size)
    box, one = RenderOptions(algorithm="tiling", samples=64), RenderOptions(algorithm="tiling", samples=1)
    win = 256
    frame(core, cam, box, 2, win)  # first touch
    b64, med64, _ = timed(lambda: frame(core, cam, box, 2, win), reps)
    _, med1, _ = timed(lambda: frame(core, cam, one, 2, win), reps)
    return {"best64": b64, "median64": med64, "median1": med1, "window": win}


def peer_part(cfg: Settings, say, rounds: int = 3) -> None:
    from renderer import _core
    from renderer.pack import core_structures, write_pack
    from renderer.scenes.office import office_flat_scene

    S, n = cfg.size, cfg.flat
    spec = f"office-flat:{n}"
    flat = office_flat_scene(n)
    core, t_octrees, t_tiling = build_core(flat)
    # Each renderer's frames are timed in a fresh process of its own, tiling's on the scene opened
    # from its pack as `hiviz render` and the farm's workers open it. (In this process, after the
    # build's gigabytes were allocated and freed, the same frames took 10 % longer.) The two take
    # turns, `rounds` times: this machine's speed drifts by a fifth within minutes, and a ratio of
    # two runs minutes apart measured the drift.
    reps = max(cfg.repeat, 15)  # a frame is 25 ms: 15 of them give a steadier median
    import tempfile

    with tempfile.TemporaryDirectory(prefix="hiviz-peer-") as tmp:
        pack = Path(tmp) / "flat.hvpack"
        write_pack(flat, pack, core_structures(core))
        del core

        def tiling_frames() -> dict:
            out = subprocess.run([sys.executable, str(Path(__file__).resolve()), "--peer-frames", str(pack),
                                  "--size", str(S), "--flat", str(n), "--repeat", str(reps)],
                                 capture_output=True, text=True, check=True, cwd=ROOT)
            return json.loads(out.stdout.strip().splitlines()[-1])

        turns = []
        for _ in range(rounds):
            turns.append((mitsuba(spec, S, 64), tiling_frames()))
        m1 = mitsuba(spec, S, 1)
    tiles = [t for _, t in turns]
    med64 = statistics.median(t["median64"] for t in tiles)
    med1 = statistics.median(t["median1"] for t in tiles)
    b64, win = min(t["best64"] for t in tiles), tiles[0]["window"]
    m64s = [m["ms"] for m, _ in turns if m]
    m64 = {"ms": statistics.median(m64s)} if m64s else None
    ratios = [m["ms"] / (t["median64"] * 1e3) for m, t in turns if m]
    say(f"## Peer: Mitsuba 3 on {spec} ({flat.triangle_count:,} triangles in one mesh), corridor camera, "
        f"{S} x {S}, both cores")
    say()
    say(f"Core build: octree {t_octrees:.1f} s, BSP trees of the one mesh {t_tiling:.1f} s. Each renderer runs in a "
        f"fresh process of its own, the two taking turns {rounds} times; the table gives the medians of "
        f"the turns. A turn's time is the median of {reps} frames (Mitsuba: of 5 renders after one "
        "that compiles its kernel). Mitsuba renders depth only (`depth` integrator, `llvm_ad_rgb`, "
        "independent sampler); tiling resolves color, coverage, Z and ids. Tiling: "
        f"{win}-pixel windows on 2 threads, the scene opened from its pack as `hiviz render` and the "
        "farm's workers open it. This machine's CPU has AVX-512, which Mitsuba's LLVM back end uses "
        "(16 rays a vector); the core is built for x86-64-v2 (SSE4.2), and built for this CPU "
        "(`HIVIZ_ARCH=native`) it was no faster here, but its finest-level masks are computed "
        f"with vector compares chosen at run time (here: `{_core.cell_masks()}`; ARCHITECTURE.md, Tiling).")
    say()
    say("| renderer | 64 samples (ms) | 1 sample (ms) | 64 / 1 |")
    say("|---|---|---|---|")
    say(f"| tiling, box filter | {med64 * 1e3:.1f} (best {b64 * 1e3:.1f}) | {med1 * 1e3:.1f} | {med64 / med1:.2f} |")
    if m64 and m1:
        say(f"| Mitsuba 3, depth | {m64['ms']:.1f} | {m1['ms']:.1f} | {m64['ms'] / m1['ms']:.1f} |")
    else:
        say("| Mitsuba 3, depth | not measured (see the run's output) | | |")
    say()
    if m64:
        turns_text = ", ".join(f"{m['ms']:.0f} / {t['median64'] * 1e3:.1f} ms" for m, t in turns if m)
        say(f"- tiling 64 (box) vs Mitsuba 64 spp: {speedup(m64['ms'], med64 * 1e3)}, turn by turn "
            f"{', '.join(f'{r:.1f}x' for r in ratios)} (Mitsuba / tiling: {turns_text}; issue target: at "
            f"least 10x, 35 ms or less; tiling took {med64 * 1e3:.1f} ms)")
    say("- the issue's reference for Mitsuba on this machine: 347 ms at 64 spp, 26x its 1 spp cost "
        "(compare with the row above, measured in this run)")
    say(f"- tiling 64 / tiling 1: {med64 / med1:.2f} (issue target: at most 3x"
        + (f"; Mitsuba 64 / 1 in this run: {m64['ms'] / m1['ms']:.1f}x" if m64 and m1 else "") + ")")
    say()


RUNNERS = {"cube": cube_part, "tower": tower_part, "modeling": modeling_part, "office": office_part,
           "peer": peer_part}


# --- the page ------------------------------------------------------------------------------------

def write_sections(path: Path, header: list[str], sections: dict[str, list[str]]) -> None:
    """Replace (or add) each part's section between its markers; keep the other parts' sections."""
    old = path.read_text() if path.exists() else ""
    kept = {name: m.group(1) for name, m in
            ((n, re.search(rf"<!-- part:{n} -->\n(.*?)<!-- /part:{n} -->\n", old, re.DOTALL)) for n in PARTS) if m}
    for name, lines in sections.items():
        kept[name] = "\n".join(lines) + "\n"
    body = "".join(f"<!-- part:{n} -->\n{kept[n]}<!-- /part:{n} -->\n" for n in PARTS if n in kept)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(header) + "\n" + body)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--parts", default=",".join(PARTS), help=f"comma separated, of {', '.join(PARTS)}")
    ap.add_argument("--quick", action="store_true",
                    help="small sizes for development (128 x 128, tower:24, office:4, office-flat:2, "
                         "one repeat); prints only, unless --out is given")
    ap.add_argument("--size", type=int)
    ap.add_argument("--repeat", type=int)
    ap.add_argument("--threads", type=int, help="cube, tower, office: 64-pixel windows on this many threads")
    ap.add_argument("--office", type=int, help="office:N (default 33)")
    ap.add_argument("--tower", type=int, help="tower:N stories (default 408)")
    ap.add_argument("--flat", type=int, help="office-flat:N for the peer (default 7)")
    ap.add_argument("--out", type=Path, help=f"default {DOC.relative_to(ROOT)} (none with --quick)")
    ap.add_argument("--peer-frames", type=Path, help=argparse.SUPPRESS)  # the peer part's child process
    args = ap.parse_args()
    from renderer.render import keep_freed_blocks

    keep_freed_blocks()  # as the farm's work horses and the local pool render
    if args.peer_frames:
        print(json.dumps(peer_frames(args.peer_frames, args.size, args.flat, args.repeat)))
        return 0
    parts = [p.strip() for p in args.parts.split(",") if p.strip()]
    unknown = sorted(set(parts) - set(PARTS))
    if unknown:
        ap.error(f"unknown part(s) {', '.join(unknown)}; choose from {', '.join(PARTS)}")
    cfg = Settings(size=128, repeat=1, office=4, tower=24, flat=2) if args.quick else Settings()
    for name in ("size", "repeat", "threads", "office", "tower", "flat"):
        if getattr(args, name) is not None:
            setattr(cfg, name, getattr(args, name))
    out = args.out if args.out is not None else (None if args.quick else DOC)
    command = ".venv/bin/python bench/tiling.py " + " ".join(sys.argv[1:])

    header = ["# Hierarchical polygon tiling: benchmarks", "",
              ("Made by `bench/tiling.py` (issue 3); each section below says the command that made it. "
               "Rerun everything with `.venv/bin/python bench/tiling.py` (or `--parts cube,tower,office,peer`, "
               "any subset; `--quick` for a small smoke run)."), "",
              "Notes:",
              ("- Painter's algorithm (`_core.painter`, renderer/core/src/painter.h): the same clipped, snapped "
               "primitives and the same jittered 4096 x 4096 samples as `zbuffer` and `tiling`, sorted back to front "
               "by their farthest vertex and painted with no depth test, then box filtered. That order is exact for "
               "the color cube (front faces of one convex solid never overlap on screen), not in general "
               "(interpenetration, cyclic overlaps). The seed ran its painter on 2048^2 samples for lack of memory; "
               "here it gets the same 64 samples per pixel as tiling."),
              ("- Tower (renderer/scenes/tower.py): one 32,352-triangle story of a 16 m bay (about 16,000 quads: "
               "the office's cubicles in four pods, columns, closed slab, bookcases), 10,344 instances in "
               "Empire-State setbacks (11 x 7 bays for stories 1-20, 9 x 7 to 36, 5 x 5 to 336, 5 x 3 to 352, "
               "1 x 1 to 408), 167.3M quads, no shell. The seed's timings (3.21 s box, 4.42 s cosine, 1.10 cells "
               "per pixel) are for its interior view (Figure 4); the exterior view is its Figure 6 kind of frame."),
              ("- Peer: Mitsuba renders depth only; tiling resolves color, coverage, Z and ids in the same time "
               "budget. Both use both cores, measured in this one run."),
              ("- Tiling's cube work and cubes culled include the boxes of BSP subtrees, culled like octree cubes "
               "(ARCHITECTURE.md, departures)."),
              ("- Tiling tiles faces (renderer/core/src/faces.h: a quad, not its two triangles), so its primitives "
               "tiled are face fragments; hzb and zbuffer count triangles."), ""]
    machine = (f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, {platform.system()}, "
               f"Python {platform.python_version()}")
    sections = {}
    for name in [p for p in PARTS if p in parts]:
        lines: list[str] = []

        def say(text: str = "", lines: list[str] = lines) -> None:
            print(text, flush=True)
            lines.append(text)

        load_before = os.getloadavg()[0]
        RUNNERS[name](cfg, say)
        threads = 2 if name == "peer" else cfg.threads
        # Under the part's heading: how it was made.
        lines[2:2] = [f"Command: `{command.strip()}` ({time.strftime('%Y-%m-%d')})  ",
                      (f"Machine: {machine}; best of {cfg.repeat} unless said, {threads} thread(s); load "
                       f"average {load_before:.2f} before the part, {os.getloadavg()[0]:.2f} after (2 cores: "
                       "above 2, other work shared them and times are not comparable)."), ""]
        sections[name] = lines
    if out is not None:
        write_sections(out, header, sections)
        print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
