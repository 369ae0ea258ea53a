"""hzb and temporal coherence give the z-buffer's image bit for bit (DESIGN.md, seed 2.1-2.3)."""

from __future__ import annotations

import numpy as np
import pytest

from renderer.render import RenderOptions, render_frame
from renderer.scene import single_mesh_scene

from .scenes import box_mesh, camera, instanced_boxes, triangle_soup


def assert_same_image(a, b):
    assert np.array_equal(a.rgba, b.rgba)
    assert np.array_equal(a.z, b.z)
    assert np.array_equal(a.prim_id, b.prim_id)
    assert np.array_equal(a.instance_id, b.instance_id)


def check_all_algorithms(scene, cams, samples=1):
    core = scene.to_core()
    previous = None
    for cam in cams:
        ref = render_frame(core, cam, RenderOptions(algorithm="zbuffer", samples=samples))
        hzb = render_frame(core, cam, RenderOptions(algorithm="hzb", samples=samples, temporal=False))
        assert_same_image(ref, hzb)
        tc = render_frame(core, cam, RenderOptions(algorithm="hzb", samples=samples, temporal=True),
                          previous=previous)
        assert_same_image(ref, tc)
        previous = tc.visible
        assert (ref.prim_id != 0xFFFFFFFF).any(), "the test scene must show something"
    return ref, hzb


def orbit(n=4, radius=10.0, height=1.0, **kw):
    return [camera((radius * np.sin(a), height, radius * np.cos(a)), **kw)
            for a in np.linspace(0, 1.0, n)]


def test_random_triangle_soup():
    pos, idx, mats, colors = triangle_soup(n=1500)
    _, hzb = check_all_algorithms(single_mesh_scene(pos, idx, mats, colors, double_sided=True), orbit())
    assert hzb.stats["nodes_culled_occlusion"] > 0, "a dense soup must let the pyramid cull something"


def test_soup_with_backface_culling_and_supersampling():
    pos, idx, mats, colors = triangle_soup(n=800, seed=3)
    check_all_algorithms(single_mesh_scene(pos, idx, mats, colors), orbit(2), samples=16)


def test_intersecting_triangles():
    # Large triangles piercing each other at many angles: visibility changes inside triangles.
    rng = np.random.default_rng(5)
    n = 40
    pos = rng.uniform(-3, 3, (n * 3, 3)).astype(np.float32)
    idx = np.arange(3 * n, dtype=np.uint32).reshape(-1, 3)
    check_all_algorithms(single_mesh_scene(pos, idx, np.arange(n, dtype=np.uint32) % 3,
                                           [[1, 0, 0], [0, 1, 0], [0, 0, 1]], double_sided=True), orbit(3))


def test_coplanar_overlap_is_order_independent():
    # Two coincident quads: equal depth everywhere; the smaller id must win in every algorithm.
    v = np.array([[-2, -2, 0], [2, -2, 0], [2, 2, 0], [-2, 2, 0]], np.float32)
    pos = np.concatenate([v, v])
    idx = np.array([[4, 5, 6], [4, 6, 7], [0, 1, 2], [0, 2, 3]], np.uint32)
    ref, _ = check_all_algorithms(single_mesh_scene(pos, idx, [0, 0, 1, 1], [[1, 0, 0], [0, 0, 1]]),
                                  [camera((0.3, 0.2, 6))])
    hit = ref.prim_id[ref.prim_id != 0xFFFFFFFF]
    assert set(np.unique(hit)) <= {0, 1}


def test_instanced_rotated_scaled_mirrored():
    scene = instanced_boxes()
    _, hzb = check_all_algorithms(scene, orbit(3, radius=14.0, height=3.0))
    assert len(np.unique(hzb.instance_id)) > 10


def test_a_flattened_instance_is_drawn_by_every_algorithm():
    """An instance whose transform has no inverse (its z axis scaled to 0: a flattened copy, which
    scene files may hold). hzb took the eye's local position from the zero inverse, picked the
    wrong faces of the octree box and culled the whole instance (found by differential fuzzing)."""
    from renderer.camera import Camera
    from renderer.scene import Prototype, Scene

    flat = np.array([[[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 0, 0]]], np.float32)
    scene = Scene([Prototype(np.array([[2, -3, -1], [6, -3, 1], [4, 3, 0]], np.float32),
                             np.array([[0, 1, 2]], np.uint32), np.zeros(1, np.uint32))],
                  np.zeros(1, np.uint32), flat, np.array([[0.8, 0.8, 0.8]], np.float32),
                  np.array([True]))
    cams = [Camera.look_at((3.2, 0, 5), (3.2, 0, 0), fov_y=20, width=32, height=32)]
    for samples in (1, 16):
        check_all_algorithms(scene, cams, samples=samples)


def test_camera_inside_geometry_and_near_plane_crossing():
    # The eye inside a box and among others: most primitives cross the near plane.
    scene = instanced_boxes(count=80, seed=2)
    cams = [camera((0.0, 0.0, 0.0), (1, 0.2, 0.3), near=0.05, fov_y=90),
            camera((2.0, 0.5, -1.0), (-3, 0, 4), near=0.5, fov_y=100)]
    check_all_algorithms(scene, cams)
    v, f = box_mesh((-5, -5, -5), (5, 5, 5))
    inside = single_mesh_scene(v, f, double_sided=True)
    ref, _ = check_all_algorithms(inside, [camera((0.5, 0.2, 0.1), (3, 1, -2), fov_y=120)])
    assert (ref.prim_id != 0xFFFFFFFF).all(), "from inside a closed box every pixel sees a wall"


def test_geometry_crossing_near_plane_is_clipped_not_dropped():
    # One big floor quad under the camera: it crosses the near plane and the image edges.
    v = np.array([[-50, 0, -50], [50, 0, -50], [50, 0, 50], [-50, 0, 50]], np.float32)
    scene = single_mesh_scene(v, [[0, 2, 1], [0, 3, 2]])
    ref, _ = check_all_algorithms(scene, [camera((0, 1, 0), (0, 0.2, -5), near=0.5)])
    # The bottom row sees floor, the top row sky.
    assert (ref.prim_id[-1] != 0xFFFFFFFF).all() and (ref.prim_id[0] == 0xFFFFFFFF).all()
    # Depth along the view axis: nearer rows are nearer.
    col = ref.z[ref.prim_id[:, 80] != 0xFFFFFFFF, 80]
    assert np.all(np.diff(col) <= 0)


@pytest.mark.parametrize("n", [2])
def test_office(n):
    from renderer.camera_path import camera_at, parse_camera_path
    from renderer.scenes.office import office_scene, walkthrough_path

    path = parse_camera_path(walkthrough_path(n, frames=6))
    cams = [camera_at(path, f, 160, 120) for f in list(path.frame_range())[:3]]
    check_all_algorithms(office_scene(n), cams)
