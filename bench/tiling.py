"""Benchmark of hierarchical polygon tiling (seed, second paper, section 9).

- The color cube of Figure 5: 192 presorted front-facing squares (384 triangles), tiled on a
  4096 x 4096 grid into a box-filtered 512 x 512 image, against the z-buffer at the same 64
  jittered samples; cells of the coverage pyramid visited per pixel (seed: .123).
- The office block (office:N, one 15K-triangle module instanced N^3 times), a corridor view:
  tiling at 64 samples (box and cosine hump) and point sampled against hzb at 64 and 1 samples;
  cells visited per pixel (seed: 1.10), coverage-pyramid bits per sample, cosine vs box cost
  (seed: 4.42 s vs 3.21 s).

Prints the figures and writes docs/benchmarks-tiling.md. Usage:
    .venv/bin/python bench/tiling.py [--office N] [--size 512] [--repeat 3] [--threads 1]
"""

from __future__ import annotations

import argparse
import platform
import sys
import time
from pathlib import Path

import numpy as np

from renderer.camera import Camera
from renderer.render import RenderOptions, render_frame
from renderer.scene import single_mesh_scene

ROOT = Path(__file__).resolve().parents[1]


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


def timed(core, camera, options: RenderOptions, repeat: int, threads: int):
    best, result = float("inf"), None
    for _ in range(repeat):
        t = time.perf_counter()
        result = render_frame(core, camera, options, window=None if threads == 1 else 64,
                              threads=threads)
        best = min(best, time.perf_counter() - t)
    return best, result


def cells_per_pixel(result, camera) -> tuple[float, float, float]:
    s, px = result.stats, camera.width * camera.height
    return (s["cells_visited_cube"] / px, s["cells_visited_polygon"] / px,
            (s["cells_visited_cube"] + s["cells_visited_polygon"]) / px)


def diff_summary(a, b) -> str:
    d = np.abs(a.rgba.astype(np.float64) - b.rgba)
    return f"{(d <= 2 / 255).mean() * 100:.3f}% of pixel channels within 2/255, mean {d.mean() * 255:.4f}/255"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--office", type=int, default=33, help="office:N block size (0 skips it)")
    ap.add_argument("--size", type=int, default=512)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--threads", type=int, default=1, help="windows of 64 pixels on this many threads")
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "benchmarks-tiling.md")
    args = ap.parse_args()
    S = args.size
    lines: list[str] = []

    def say(text: str = "") -> None:
        print(text, flush=True)
        lines.append(text)

    say("# Hierarchical polygon tiling: benchmarks")
    say()
    say(f"Command: `.venv/bin/python bench/tiling.py --office {args.office} --size {S} "
        f"--repeat {args.repeat} --threads {args.threads}`  ")
    say(f"Machine: {platform.processor() or platform.machine()}, {platform.system()}, "
        f"Python {platform.python_version()}; best of {args.repeat}, {args.threads} thread(s). "
        "The machine is shared with other work, so absolute times vary by tens of percent.")
    say()

    # --- the color cube (Figure 5) ---------------------------------------------------------------
    cube = color_cube().to_core()
    cam = Camera.look_at((2.2, 2.0, 2.4), (0, 0, 0), fov_y=40, near=0.1, far=20, width=S, height=S)
    render_frame(cube, cam, RenderOptions(algorithm="tiling", samples=64))  # tables, first touch
    t_tile, tile = timed(cube, cam, RenderOptions(algorithm="tiling", samples=64), args.repeat, args.threads)
    t_cos, _ = timed(cube, cam, RenderOptions(algorithm="tiling", samples=64, filter="cosine"),
                     args.repeat, args.threads)
    t_zb, zb = timed(cube, cam, RenderOptions(algorithm="zbuffer", samples=64), args.repeat, args.threads)
    t_pt, _ = timed(cube, cam, RenderOptions(algorithm="tiling", samples=1), args.repeat, args.threads)
    t_zb1, _ = timed(cube, cam, RenderOptions(algorithm="zbuffer", samples=1), args.repeat, args.threads)
    cc, cp, ct = cells_per_pixel(tile, cam)
    bits = 8 * tile.stats["coverage_pyramid_bytes"] / tile.stats["samples"]
    say(f"## Color cube (seed Figure 5): 192 squares (384 triangles), {S} x {S}, 8 x 8 samples")
    say()
    say("| renderer | time (ms) | seed |")
    say("|---|---|---|")
    say(f"| tiling, 64 samples, box | {t_tile * 1e3:.1f} | .357 s (75 MHz R8000) |")
    say(f"| tiling, 64 samples, cosine hump | {t_cos * 1e3:.1f} | |")
    say(f"| zbuffer, 64 samples (8 x 8 supersampled) | {t_zb * 1e3:.1f} | |")
    say(f"| tiling, point sampled | {t_pt * 1e3:.1f} | .087 s |")
    say(f"| zbuffer, 1 sample | {t_zb1 * 1e3:.1f} | |")
    say("| painter's algorithm on the same grid | not implemented | 1.91 s at 2048^2 |")
    say()
    say(f"- tiling / zbuffer at 64 samples: {t_zb / t_tile:.1f}x faster")
    say(f"- pyramid cells visited per pixel: {ct:.3f} (cubes {cc:.3f}, polygons {cp:.3f}; seed .123 "
        "for quads, here two triangles a square); ancestors read on the way to enclosing cells: "
        f"{tile.stats['cells_visited_path'] / (S * S):.3f} more")
    say(f"- coverage pyramid: {tile.stats['coverage_pyramid_bytes']} bytes, {bits:.3f} bits per sample")
    say(f"- image vs zbuffer 64: {diff_summary(tile, zb)}")
    say()

    # --- the office block --------------------------------------------------------------------------
    if args.office > 0:
        from renderer.scenes import load_scene_spec
        from renderer.scenes.office import corridor_camera

        n = args.office
        t = time.perf_counter()
        scene = load_scene_spec(f"office:{n}")
        t_load = time.perf_counter() - t
        t = time.perf_counter()
        core = scene.to_core()
        t_build = time.perf_counter() - t
        info = core.tiling_info
        key = corridor_camera(n)["keys"][0]
        cam = Camera.look_at(key["position"], key["look_at"], key.get("up", (0, 1, 0)), fov_y=key["fov_y"],
                             near=key["near"], far=key["far"], width=S, height=S)
        say(f"## Office block office:{n}: {scene.triangle_count:,} triangles, {scene.instance_count:,} "
            f"instances, corridor camera, {S} x {S}")
        say()
        say(f"Scene load {t_load:.1f} s; core build (octrees, octrees of BSP trees, instance order) "
            f"{t_build:.2f} s: {info['fragments']:,} BSP fragments from one "
            f"{scene.prototypes[0].triangle_count:,}-triangle module, {info['cuts']:,} cuts, "
            f"{info['conflict_groups']} conflict groups, {info['bytes'] / 1e6:.1f} MB.")
        say()
        runs = [("tiling, 64 samples, box", RenderOptions(algorithm="tiling", samples=64)),
                ("tiling, 64 samples, cosine hump", RenderOptions(algorithm="tiling", samples=64, filter="cosine")),
                ("tiling, point sampled", RenderOptions(algorithm="tiling", samples=1)),
                ("hzb, 64 samples (8 x 8 supersampled)", RenderOptions(algorithm="hzb", samples=64, temporal=False)),
                ("hzb, 1 sample", RenderOptions(algorithm="hzb", samples=1, temporal=False))]
        results = {}
        say("| renderer | time (ms) | cells visited / pixel (cube + polygon) | primitives tiled | cubes culled |")
        say("|---|---|---|---|---|")
        for label, opts in runs:
            dt, r = timed(core, cam, opts, args.repeat if opts.algorithm == "tiling" else 1, args.threads)
            results[label] = (dt, r)
            s = r.stats
            if opts.algorithm == "tiling":
                cc, cp, ct = cells_per_pixel(r, cam)
                path = s["cells_visited_path"] / (S * S)
                cells = f"{ct:.2f} ({cc:.2f} + {cp:.2f}); + {path:.2f} on paths from the root"
            else:
                cells = f"{s['pyramid_cells_visited'] / (S * S):.2f} (z-pyramid)"
            say(f"| {label} | {dt * 1e3:.0f} | {cells} | {s['prims_tiled']:,} | {s['nodes_culled_occlusion']:,} |")
        say()
        t_box, box = results["tiling, 64 samples, box"]
        t_cos, _ = results["tiling, 64 samples, cosine hump"]
        t_h64, h64 = results["hzb, 64 samples (8 x 8 supersampled)"]
        t_pt, _ = results["tiling, point sampled"]
        bits = 8 * box.stats["coverage_pyramid_bytes"] / box.stats["samples"]
        say(f"- tiling 64 (box) vs hzb 64: {t_h64 / t_box:.1f}x faster (issue target: at least 5x)")
        say(f"- cosine hump / box: {t_cos / t_box:.2f} (seed: 4.42 s / 3.21 s = 1.38)")
        say(f"- 64 samples / point sampled (tiling): {t_box / t_pt:.2f}")
        say(f"- coverage pyramid: {bits:.3f} bits per sample (issue target: at most 1.2)")
        say(f"- lazy z-buffer: {box.stats['lazy_z_groups']} conflict groups, {box.stats['lazy_z_cells']} cells")
        say(f"- image vs hzb 64: {diff_summary(box, h64)}")
        say()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text("\n".join(lines) + "\n")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
