"""Fill rule, work images and stats (seed 4.3)."""

from __future__ import annotations

import numpy as np

from renderer.render import RenderOptions, render_frame, render_window
from renderer.scene import single_mesh_scene

from .scenes import camera, instanced_boxes, triangle_soup


def grid_mesh(n=37, size=4.0, jitter=0.0, seed=0):
    """A flat n x n grid of triangles in the z = 0 plane, vertices shared between neighbours."""
    rng = np.random.default_rng(seed)
    xs = np.linspace(-size, size, n + 1)
    gx, gy = np.meshgrid(xs, xs)
    pos = np.stack([gx, gy, np.zeros_like(gx)], -1).reshape(-1, 3)
    interior = (np.abs(pos[:, 0]) < size) & (np.abs(pos[:, 1]) < size)
    pos[interior, :2] += rng.uniform(-jitter, jitter, (interior.sum(), 2))
    idx = []
    for j in range(n):
        for i in range(n):
            a, b, c, d = j * (n + 1) + i, j * (n + 1) + i + 1, (j + 1) * (n + 1) + i, (j + 1) * (n + 1) + i + 1
            idx += [[a, b, d], [a, d, c]]
    return pos.astype(np.float32), np.array(idx, np.uint32)


def test_shared_edges_have_no_cracks_and_no_double_hits():
    pos, idx = grid_mesh(jitter=0.04)
    core = single_mesh_scene(pos, idx).to_core()
    for samples in (1, 16):
        # The grid fills the whole view: every sample is covered exactly once.
        cam = camera((0.1, 0.05, 3.0), (0.1, 0.05, 0), w=97, h=83)
        r = render_frame(core, cam, RenderOptions(algorithm="zbuffer", samples=samples))
        assert (r.prim_id != 0xFFFFFFFF).all()
        assert r.stats["samples_traversed"] == 97 * 83 * samples
        assert np.all(r.work["polygon"] == samples)


def test_work_images_agree_with_stats():
    pos, idx, mats, colors = triangle_soup(n=1000)
    core = single_mesh_scene(pos, idx, mats, colors, double_sided=True).to_core()
    cam = camera(w=128, h=96)
    hzb = render_window(core, cam, (0, 0, 128, 96), RenderOptions(algorithm="hzb"))
    assert np.isclose(hzb.work["pyramid"].sum(), hzb.stats["pyramid_cells_visited"], rtol=1e-4)
    assert hzb.work["polygon"].sum() == hzb.stats["samples_traversed"]
    zb = render_window(core, cam, (0, 0, 128, 96), RenderOptions(algorithm="zbuffer"))
    assert zb.work["polygon"].sum() == zb.stats["samples_traversed"]
    assert zb.work["pyramid"].sum() == 0
    # The naive depth complexity exceeds what hzb tiles; hzb tests fewer than the baseline draws.
    assert zb.work["polygon"].mean() > hzb.work["polygon"].mean()
    assert hzb.stats["prims_tiled"] < zb.stats["prims_tiled"]
    assert hzb.stats["prims_tiled"] <= hzb.stats["prims_tested"] <= hzb.stats["prims_front_facing"]
    assert hzb.stats["prims_front_facing"] <= hzb.stats["prims_in_frustum"] <= hzb.stats["prims_considered"]
    assert hzb.stats["pixels_written"] >= (hzb.prim_id != 0xFFFFFFFF).sum()


def test_without_pyramid_tiles_cube_faces_and_matches():
    core = instanced_boxes(count=80).to_core()
    cam = camera((2, 3, 16), w=120, h=90)
    ref = render_frame(core, cam, RenderOptions(algorithm="zbuffer"))
    nopyr = render_frame(core, cam, RenderOptions(algorithm="hzb", use_pyramid=False, temporal=False))
    assert np.array_equal(ref.prim_id, nopyr.prim_id) and np.array_equal(ref.rgba, nopyr.rgba)
    assert nopyr.stats["pyramid_cells_visited"] == 0 and nopyr.stats["cube_samples_traversed"] > 0
    assert nopyr.work["cube"].sum() == nopyr.stats["cube_samples_traversed"]


def test_depth_is_view_axis_distance():
    v = np.array([[-5, -5, -3], [5, -5, -3], [5, 5, -3], [-5, 5, -3]], np.float32)
    core = single_mesh_scene(v, [[0, 1, 2], [0, 2, 3]]).to_core()
    r = render_frame(core, camera((0, 0, 2), (0, 0, -1), w=64, h=64, fov_y=60), RenderOptions(algorithm="hzb"))
    assert np.allclose(r.z, 5.0, rtol=1e-5)  # a plane facing the camera: constant depth
    assert np.isinf(render_frame(core, camera((0, 0, 2), (0, 0, 9), w=8, h=8), RenderOptions()).z).all()


def test_supersampling_gives_fractional_coverage_on_edges():
    v = np.array([[-1, -1, 0], [1, -1, 0], [0, 1, 0]], np.float32)
    core = single_mesh_scene(v, [[0, 1, 2]], colors=[[1, 1, 1]]).to_core()
    cam = camera((0, 0, 4), w=64, h=64)
    r = render_frame(core, cam, RenderOptions(samples=64, ambient=1.0))
    alpha = r.rgba[..., 3]
    assert ((alpha > 0) & (alpha < 1)).sum() > 40  # edge pixels partially covered
    assert np.allclose(r.rgba[..., 0], alpha)  # white, premultiplied
