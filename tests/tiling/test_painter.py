"""The painter's-algorithm baseline of the tiling benchmark (renderer/core/src/painter.h)."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np

from renderer import _core
from renderer.camera import Camera
from renderer.render import RenderOptions, render_frame, window_grid
from renderer.scene import single_mesh_scene

BENCH = Path(__file__).resolve().parents[2] / "bench" / "tiling.py"


def bench_module():
    """bench/tiling.py, for the very color cube the benchmark renders."""
    spec = importlib.util.spec_from_file_location("bench_tiling", BENCH)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up while it executes
    spec.loader.exec_module(module)
    return module


def painter(core, camera: Camera, window=None, samples: int = 64) -> dict:
    window = window or (0, 0, camera.width, camera.height)
    return _core.painter(core, camera.to_core(), window, samples=samples)


def cube_camera(size: int) -> Camera:
    return Camera.look_at((2.2, 2.0, 2.4), (0, 0, 0), fov_y=40, near=0.1, far=20, width=size, height=size)


def squares(quads: list[tuple[float, float, float, float, float]]):
    """Axis-aligned squares facing +z: (x0, y0, x1, y1, z) each, one material apiece."""
    pos, idx = [], []
    for x0, y0, x1, y1, z in quads:
        b = len(pos)
        pos += [(x0, y0, z), (x1, y0, z), (x1, y1, z), (x0, y1, z)]
        idx += [(b, b + 1, b + 2), (b, b + 2, b + 3)]
    n = len(quads)
    colors = np.array([(0.9, 0.2, 0.1), (0.1, 0.3, 0.9), (0.2, 0.8, 0.3), (0.8, 0.8, 0.2)][:n], np.float32)
    return single_mesh_scene(np.array(pos, np.float32), np.array(idx, np.uint32),
                             np.repeat(np.arange(n, dtype=np.uint32), 2), colors)


def assert_box_filtered_match(got: np.ndarray, ref: np.ndarray) -> None:
    """The tiling tests' tolerance for box-filtered 64-sample images."""
    diff = np.abs(got.astype(np.float64) - ref)
    for c in range(4):
        assert (diff[..., c] <= 2 / 255).mean() >= 0.999, f"channel {c}"
        assert diff[..., c].mean() < 0.1 / 255, f"channel {c}"


def test_painter_on_the_color_cube_matches_zbuffer_at_64_samples():
    core = bench_module().color_cube().to_core()
    cam = cube_camera(96)
    ref = render_frame(core, cam, RenderOptions(algorithm="zbuffer", samples=64))
    got = painter(core, cam)
    assert got["stats"]["prims_tiled"] == 384  # every square of the three faces is painted
    assert ref.rgba[..., 3].max() == 1.0 and ref.rgba[..., 3].min() == 0.0
    assert_box_filtered_match(got["rgba"], ref.rgba)
    # The same samples and shading as the z-buffer: nothing but order could differ, and the
    # cube's front faces never overlap on screen, so the pixels are equal bit for bit.
    assert np.array_equal(got["rgba"], ref.rgba)
    assert np.array_equal(got["z"], ref.z) and np.array_equal(got["prim_id"], ref.prim_id)


def test_painter_paints_far_before_near():
    # The near square comes first in the mesh: painted in mesh order it would be overwritten.
    scene = squares([(-0.5, -0.5, 0.5, 0.5, 0.0), (-1.0, -0.2, 0.3, 1.0, -1.0)])
    core = scene.to_core()
    cam = Camera.look_at((0.2, 0.1, 3.0), (0, 0, 0), fov_y=60, near=0.1, far=20, width=64, height=64)
    ref = render_frame(core, cam, RenderOptions(algorithm="zbuffer", samples=64))
    got = painter(core, cam)
    near = np.isin(ref.prim_id, [0, 1])
    far = np.isin(ref.prim_id, [2, 3])
    assert near.sum() > 100 and far.sum() > 100  # both are seen, the near one covers part of the far
    assert np.array_equal(got["prim_id"], ref.prim_id)
    assert_box_filtered_match(got["rgba"], ref.rgba)


def test_painter_is_not_exact_for_interpenetrating_polygons():
    # Two triangles crossing each other: no back-to-front order of whole polygons exists, and
    # painting (no depth test) must show one of them in front where the z-buffer shows the other.
    pos = np.array([(-1, -1, -1), (1, -1, 1), (0, 1, 0), (1, -0.8, -1), (-1, -0.8, 1), (0, 1.2, 0)], np.float32)
    scene = single_mesh_scene(pos, np.array([(0, 1, 2), (3, 4, 5)], np.uint32), np.array([0, 1], np.uint32),
                              np.array([(0.9, 0.2, 0.1), (0.1, 0.3, 0.9)], np.float32), double_sided=True)
    core = scene.to_core()
    cam = Camera.look_at((0, 0, 4), (0, 0, 0), fov_y=50, near=0.1, far=20, width=64, height=64)
    ref = render_frame(core, cam, RenderOptions(algorithm="zbuffer", samples=1))
    got = painter(core, cam, samples=1)
    hit = ref.prim_id != 0xFFFFFFFF
    assert np.array_equal(got["prim_id"] != 0xFFFFFFFF, hit)  # same coverage
    wrong = (got["prim_id"] != ref.prim_id) & hit
    assert 50 < wrong.sum() < hit.sum() // 2  # wrong on one side of the crossing line only


def test_painter_windows_stitch_into_the_frame():
    core = bench_module().color_cube().to_core()
    cam = cube_camera(80)
    frame = painter(core, cam)
    for x, y, w, h in window_grid(80, 80, 32):
        part = painter(core, cam, (x, y, w, h))
        assert np.array_equal(part["rgba"], frame["rgba"][y:y + h, x:x + w])
