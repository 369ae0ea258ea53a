"""Exact coverage, hidden polygons, degenerate input, conflict groups, stored structures."""

from __future__ import annotations

import numpy as np
import pytest

from renderer.camera import Camera
from renderer.render import RenderOptions, render_frame
from renderer.scene import Prototype, Scene, single_mesh_scene

NO_HIT = 0xFFFFFFFF


def square_camera(size: int = 128) -> Camera:
    # fov 90 at the origin looking down -Z: x = +-0.5 at depth 1 lands on pixel boundaries.
    return Camera.look_at((0, 0, 0), (0, 0, -1), fov_y=90, near=0.01, far=10, width=size, height=size)


def quad(x0, y0, x1, y1, z):
    pos = np.array([[x0, y0, z], [x1, y0, z], [x1, y1, z], [x0, y1, z]], np.float32)
    return pos, np.array([[0, 1, 2], [0, 2, 3]], np.uint32)


@pytest.mark.parametrize("samples", [1, 64])
def test_axis_aligned_square_covering_whole_cells_is_covered_exactly(samples):
    # [-0.5, 0.5]^2 at depth 1 covers pixels [32, 96)^2 exactly: 8 x 8 cells of 8 x 8 pixels.
    pos, idx = quad(-0.5, -0.5, 0.5, 0.5, -1.0)
    core = single_mesh_scene(pos, idx).to_core()
    cam = square_camera()
    got = render_frame(core, cam, RenderOptions(algorithm="tiling", samples=samples))
    ref = render_frame(core, cam, RenderOptions(algorithm="zbuffer", samples=samples))
    alpha = got.rgba[..., 3]
    assert (alpha[32:96, 32:96] == 1).all()
    outside = np.ones_like(alpha, bool)
    outside[31:97, 31:97] = False
    assert (alpha[outside] == 0).all()
    # The rim: only samples lying exactly on the square's edges, which the fill rule assigns.
    assert np.array_equal(alpha, ref.rgba[..., 3])
    assert np.array_equal(got.prim_id, ref.prim_id) or samples == 64
    # Whole cells are written at coarse levels: far fewer cells visited than pixels covered.
    assert got.stats["cells_visited_polygon"] < 0.2 * 64 * 64


@pytest.mark.parametrize("samples", [1, 64])
def test_polygon_entirely_behind_another_touches_no_sample(samples):
    front, fi = quad(-3, -3, 3, 3, -1.0)
    back = np.array([[-0.3, -0.3, -2], [0.3, -0.3, -2], [0.0, 0.4, -2]], np.float32)
    pos = np.concatenate([back, front])  # the hidden one first in the arrays
    idx = np.concatenate([[[0, 1, 2]], fi + 3]).astype(np.uint32)
    core = single_mesh_scene(pos, idx).to_core()
    got = render_frame(core, square_camera(64), RenderOptions(algorithm="tiling", samples=samples))
    assert not (got.prim_id == 0).any()
    assert got.stats["pixels_written"] == 64 * 64 * samples  # each sample written once, by the front quad
    assert got.stats["prims_tiled"] == 2  # the front quad is one face (faces.h)
    assert set(np.unique(got.prim_id)) == {1, 2}  # ... showing both its triangles' ids


def test_hidden_instance_is_culled_by_its_silhouette():
    fp, fi = quad(-3, -3, 3, 3, 0.0)
    sv = np.array([[-0.2, -0.2, 0], [0.2, -0.2, 0], [0.0, 0.2, 0]], np.float32)
    protos = [Prototype(fp, fi, np.zeros(2, np.uint32)), Prototype(sv, np.array([[0, 1, 2]], np.uint32),
                                                                    np.zeros(1, np.uint32))]
    xf = np.zeros((2, 3, 4), np.float32)
    xf[:, :, :3] = np.eye(3)
    xf[0, :, 3] = (0, 0, -1)
    xf[1, :, 3] = (0, 0, -3)
    scene = Scene(protos, np.array([0, 1], np.uint32), xf, np.array([[0.5, 0.5, 0.5]], np.float32),
                  np.zeros(1, bool))
    got = render_frame(scene.to_core(), square_camera(64), RenderOptions(algorithm="tiling", samples=64))
    assert got.stats["nodes_culled_occlusion"] >= 1
    assert got.stats["prims_considered"] == 1  # the front quad (one face); the hidden triangle is never looked at
    assert not (got.instance_id == 1).any()


def test_a_prototype_of_degenerate_triangles_only_is_drawn_as_nothing_not_refused():
    """It makes no BSP fragment, which tiling took for a prototype over its piece budget: the
    whole scene was refused, "its triangles cut each other into too many pieces"."""
    seen = Prototype(np.array([[-1, -1, 0], [1, -1, 0], [0, 1, 0]], np.float32),
                     np.array([[0, 1, 2]], np.uint32), np.zeros(1, np.uint32))
    cam = Camera.look_at((0.1, 0.05, 3), (0, 0, 0), width=32, height=32)
    for points in ([[0.2, 0.2, 0.5]] * 3, [[0, 0, 0.5], [1, 1, 0.5], [2, 2, 0.5]]):
        flat = Prototype(np.array(points, np.float32), np.array([[0, 1, 2]], np.uint32),
                         np.zeros(1, np.uint32))
        scene = Scene([seen, flat], np.array([0, 1], np.uint32),
                      np.repeat(np.eye(3, 4, dtype=np.float32)[None], 2, 0),
                      np.array([[0.8, 0.8, 0.8]], np.float32), np.array([False]))
        core = scene.to_core()
        ref = render_frame(core, cam, RenderOptions(algorithm="zbuffer", samples=64))
        got = render_frame(core, cam, RenderOptions(algorithm="tiling", samples=64))
        assert ref.rgba[..., 3].sum() > 0
        assert np.abs(got.rgba[..., 3] - ref.rgba[..., 3]).max() < 1e-6


def test_degenerate_and_sliver_triangles_never_crash_nor_write_nan():
    rng = np.random.default_rng(3)
    pos = [[0, 0, -1], [0, 0, -1], [0, 0, -1],  # a point
           [-1, 0, -2], [0, 0, -2], [1, 0, -2],  # collinear
           [-2, -1, -1.5], [2, -0.999, -1.5], [2, -0.998, -1.5],  # a sliver
           [-0.1, 0, 0.5], [0.1, 0, -3], [0, 0.1, -3],  # crosses the near plane and the eye
           [-50, -50, -0.02], [50, -50, -0.02], [0, 80, -0.02],  # huge, just beyond near
           [-1, -1, 5], [1, -1, 5], [0, 1, 5],  # behind the camera
           [0, 0, -200], [1, 0, -200], [0, 1, -5]]  # crosses the far plane
    for _ in range(30):  # needles
        c = rng.uniform(-1, 1, 3) + (0, 0, -2)
        d = rng.normal(0, 1, 3)
        pos += [c, c + d, c + d * (1 + 1e-6) + rng.normal(0, 1e-5, 3)]
    pos = np.array(pos, np.float32)
    idx = np.arange(len(pos), dtype=np.uint32).reshape(-1, 3)
    core = single_mesh_scene(pos, idx, double_sided=True).to_core()
    cam = Camera.look_at((0, 0, 0), (0, 0, -1), fov_y=60, near=0.01, far=100, width=96, height=80)
    ref = render_frame(core, cam, RenderOptions(algorithm="zbuffer", samples=64))
    for samples, filt in ((64, "box"), (64, "cosine"), (1, "box")):
        got = render_frame(core, cam, RenderOptions(algorithm="tiling", samples=samples, filter=filt))
        assert np.isfinite(got.rgba).all() and not np.isnan(got.z).any()
        if samples == 64 and filt == "box":
            diff = np.abs(got.rgba - ref.rgba)
            assert (diff <= 2 / 255).mean() >= 0.999 and diff.mean() < 0.1 / 255


def test_overlapping_instances_are_resolved_exactly_by_lazy_z(instanced_scene, camera):
    core = instanced_scene.to_core()
    assert core.tiling_info["conflict_groups"] >= 1
    ref = render_frame(core, camera, RenderOptions(algorithm="zbuffer", samples=1))
    got = render_frame(core, camera, RenderOptions(algorithm="tiling", samples=1))
    assert got.stats["lazy_z_groups"] >= 1 and got.stats["lazy_z_cells"] > 0
    assert np.array_equal(got.instance_id, ref.instance_id)
    assert np.array_equal(got.prim_id, ref.prim_id)


@pytest.mark.parametrize("double_sided", [True, False])
def test_a_flattened_instance_keeps_the_zbuffers_tie_rule(double_sided):
    # A box's z = -0.5 and z = +0.5 faces, flattened onto z = 0 by an instance transform with no
    # inverse: every sample is a tie, which the z-buffer gives the smaller primitive. No eye in
    # the instance's space orders its BSP tree, so tiling resolves it by the lazy z-buffer.
    v = np.array([[x, y, z] for z in (-0.5, 0.5) for y in (-0.5, 0.5) for x in (-0.5, 0.5)], np.float32)
    faces = np.array([[0, 2, 1], [1, 2, 3], [4, 5, 6], [5, 7, 6]], np.uint32)
    flat = np.array([[[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 0, 0]]], np.float32)
    scene = Scene([Prototype(v, faces, np.zeros(4, np.uint32))], np.zeros(1, np.uint32), flat,
                  np.array([[0.8, 0.8, 0.8]], np.float32), np.array([double_sided]))
    core = scene.to_core()
    for eye in ((0.2, 0.1, 3.0), (0.2, 0.1, -3.0)):
        cam = Camera.look_at(eye, (0, 0, 0), fov_y=40, width=48, height=48)
        options = {"samples": 1, "cull_backfaces": False}
        ref = render_frame(core, cam, RenderOptions(algorithm="zbuffer", **options))
        got = render_frame(core, cam, RenderOptions(algorithm="tiling", **options))
        assert (ref.prim_id != NO_HIT).sum() > 400
        assert np.array_equal(got.prim_id, ref.prim_id) and got.stats["lazy_z_groups"] == 1


def test_stored_structures_render_the_same(crossing_scene, camera):
    core = crossing_scene.to_core()
    blob = core.octree_blob()
    again = crossing_scene.to_core(octrees=blob)
    assert again.tiling_info == core.tiling_info
    opts = RenderOptions(algorithm="tiling", samples=64, filter="cosine")
    a, b = render_frame(core, camera, opts), render_frame(again, camera, opts)
    assert np.array_equal(a.rgba, b.rgba) and np.array_equal(a.prim_id, b.prim_id)
    with pytest.raises(ValueError):
        crossing_scene.to_core(octrees=blob[: len(blob) - 40])


def test_work_images_and_stats(crossing_scene, camera):
    got = render_frame(crossing_scene.to_core(), camera, RenderOptions(algorithm="tiling", samples=64))
    s, w = got.stats, got.work
    pixels = camera.width * camera.height
    # Amortized visits (seed 9): each visit spreads 1 over its cell's pixels in the window.
    assert abs(w["polygon"].sum() - s["cells_visited_polygon"]) < 1e-2 * s["cells_visited_polygon"]
    assert abs(w["cube"].sum() - s["cells_visited_cube"]) < 1e-2 * max(1, s["cells_visited_cube"])
    # No z-pyramid in tiling: the images add up to the cells visited (they added up to twice that).
    assert not w["pyramid"].any()
    # A little over one bit per sample (4.1).
    bits = 8 * s["coverage_pyramid_bytes"] / s["samples"]
    assert 1.0 <= bits < 1.1
    assert 0 < s["cells_visited_polygon"] / pixels < 5


def _pixel_point(x: float, y: float, size: int) -> list[float]:
    """The point at depth 1 that square_camera(size) shows at pixel position (x, y)."""
    return [2 * x / size - 1, 1 - 2 * y / size, -1.0]


def test_a_small_polygon_costs_the_same_on_a_coarse_border():
    # A 3-pixel triangle on the window's middle lines (the borders of the root's cells) is
    # tiled from cells of its own size, as it is 8, 32 or 104 pixels away (same offsets in its
    # 8-pixel cells); tiled into the smallest enclosing cell it started at the root.
    size = 512
    visits = set()
    for d in (0, 8, 32, -104):
        corners = [(254.6 + d, 254.3 + d), (257.4 + d, 255.1 + d), (255.7 + d, 257.6 + d)]
        pos = np.array([_pixel_point(x, y, size) for x, y in corners], np.float32)
        core = single_mesh_scene(pos, np.array([[0, 2, 1]], np.uint32)).to_core()
        got = render_frame(core, square_camera(size), RenderOptions(algorithm="tiling", samples=64))
        assert got.stats["pixels_written"] > 200
        visits.add(got.stats["cells_visited_polygon"])
    assert len(visits) == 1


def test_no_pixel_outside_a_polygons_bounding_box_is_visited():
    # Next to a vertex, the edges' conservative table masks leave pixels active that lie on both
    # edges' lines but outside the polygon; its bounding box keeps tiling out of them. A pixel
    # visited gets 1 in the work image; coarser visits spread less than 1 over their pixels.
    size = 512
    rng = np.random.default_rng(3)
    for _ in range(20):
        corners = rng.uniform(40, 470, 2) + rng.normal(0, 25, (3, 2))
        pos = np.array([_pixel_point(x, y, size) for x, y in corners], np.float32)
        core = single_mesh_scene(pos, np.array([[0, 1, 2]], np.uint32)).to_core()
        got = render_frame(core, square_camera(size),
                           RenderOptions(algorithm="tiling", samples=64, cull_backfaces=False))
        assert got.stats["pixels_written"] > 0
        # The renderer's box is of its snapped vertices (1/256 pixel): a margin keeps this one wider.
        margin = 1 / 64
        (x0, y0) = np.floor(corners.min(0) - margin).astype(int)
        (x1, y1) = np.floor(corners.max(0) + margin).astype(int)
        outside = got.work["polygon"].copy()
        outside[y0:y1 + 1, x0:x1 + 1] = 0
        assert (outside < 1).all()


def test_a_color_too_bright_to_filter_is_refused_with_the_reason():
    # The box filter sums a pixel's 64 samples in 32 bits (filter.h); a color past 256 is refused
    # rather than wrapped around, one at the bound is filtered exactly, and the other filters
    # (64-bit sums) and point sampling take it.
    pos, idx = quad(-0.5, -0.5, 0.5, 0.5, -1.0)
    cam = square_camera(64)
    lit = {"algorithm": "tiling", "ambient": 1.0}
    with pytest.raises(ValueError, match="at most 256"):
        render_frame(single_mesh_scene(pos, idx, colors=[[256.5, 0, 0]]).to_core(), cam,
                     RenderOptions(samples=64, **lit))
    got = render_frame(single_mesh_scene(pos, idx, colors=[[256.0, 0, 0]]).to_core(), cam,
                       RenderOptions(samples=64, **lit))
    assert got.rgba[32, 32, 0] == 256.0
    bright = single_mesh_scene(pos, idx, colors=[[1000.0, 0, 0]]).to_core()
    for options in (RenderOptions(samples=64, filter="cosine", **lit), RenderOptions(samples=1, **lit)):
        assert render_frame(bright, cam, options).rgba[32, 32, 0] == pytest.approx(1000.0)


@pytest.mark.parametrize("samples,filter_", [(1, "box"), (64, "box"), (64, "cosine")])
def test_a_scene_with_no_instances_renders_the_background(samples, filter_):
    proto = Prototype(np.array([[0, 0, -1], [1, 0, -1], [0, 1, -1]], np.float32), np.array([[0, 1, 2]], np.uint32),
                      np.zeros(1, np.uint32))
    scene = Scene([proto], np.zeros(0, np.uint32), np.zeros((0, 3, 4), np.float32), np.array([[0.5, 0.5, 0.5]], np.float32),
                  np.zeros(1, bool))
    core = scene.to_core()
    background = (0.2, 0.3, 0.4, 1.0)
    opts = RenderOptions(algorithm="tiling", samples=samples, filter=filter_, background=background)
    got = render_frame(core, square_camera(64), opts)
    ref = render_frame(core, square_camera(64), RenderOptions(algorithm="zbuffer", samples=samples, background=background))
    assert np.abs(got.rgba - np.array(background, np.float32)).max() <= 1 / 255  # 16-bit color when filtered
    assert np.abs(got.rgba - ref.rgba).max() <= 2 / 255
    assert (got.prim_id == NO_HIT).all() and (got.instance_id == NO_HIT).all() and np.isinf(got.z).all()
    windowed = render_frame(core, square_camera(64), opts, window=32, threads=2)
    assert np.array_equal(windowed.rgba, got.rgba)
