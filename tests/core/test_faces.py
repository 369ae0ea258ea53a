"""Faces (renderer/core/src/faces.h): consecutive coplanar triangles of one material that form a
convex polygon are one face, shaded once, so a quad shows no seam in any algorithm."""

from __future__ import annotations

import numpy as np
import pytest

from renderer.camera import Camera
from renderer.render import RenderOptions, render_frame
from renderer.scene import single_mesh_scene

SQUARE = np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], np.float32)


def faces(positions, indices, materials=None) -> int:
    scene = single_mesh_scene(positions, indices, materials, colors=np.array([[0.8, 0.6, 0.4], [0.2, 0.9, 0.3]]))
    return scene.to_core().build_info["faces"]


def test_a_quad_is_one_face_and_a_fan_of_four_is_one_face():
    assert faces(SQUARE, [[0, 1, 2], [0, 2, 3]]) == 1
    # Duplicated vertices (as glTF splits them for normals) still meet: positions are compared.
    assert faces(np.concatenate([SQUARE[:3], SQUARE[[0, 2, 3]]]), [[0, 1, 2], [3, 4, 5]]) == 1
    hexagon = np.array([[np.cos(a), np.sin(a), 0] for a in np.arange(6) * np.pi / 3], np.float32)
    assert faces(hexagon, [[0, 1, 2], [0, 2, 3], [0, 3, 4], [0, 4, 5]]) == 1


@pytest.mark.parametrize("why, positions, indices, materials", [
    ("bent", np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0.01], [-1, 1, 0]], np.float32), [[0, 1, 2], [0, 2, 3]], None),
    ("concave", np.array([[-1, -1, 0], [1, -1, 0], [0, -0.5, 0], [0, 1, 0]], np.float32), [[0, 1, 2], [0, 2, 3]], None),
    ("materials", SQUARE, [[0, 1, 2], [0, 2, 3]], [0, 1]),
    ("flipped", SQUARE, [[0, 1, 2], [0, 3, 2]], None),
    ("apart", np.concatenate([SQUARE, SQUARE + [3, 0, 0]]), [[0, 1, 2], [4, 6, 7]], None),
])
def test_triangles_that_do_not_form_a_convex_face_stay_apart(why, positions, indices, materials):
    assert faces(positions, indices, materials) == 2, why


def test_non_consecutive_triangles_are_not_merged():
    # Triangles 0 and 2 make the square, triangle 1 lies elsewhere: the z-buffer's tie rule
    # (the smaller id wins) could not be kept by a face of 0 and 2.
    pos = np.concatenate([SQUARE, SQUARE + [3, 0, 0]])
    assert faces(pos, [[0, 1, 2], [4, 5, 6], [0, 2, 3]]) == 3


@pytest.mark.parametrize("algorithm, samples", [("zbuffer", 1), ("hzb", 1), ("tiling", 1), ("tiling", 64)])
def test_a_quad_is_shaded_once_in_every_algorithm(algorithm, samples):
    # Flat shading looks along the face's first triangle's centroid: a seam along the diagonal
    # would show the two triangles' different angles to the eye.
    scene = single_mesh_scene(SQUARE * 4, [[0, 1, 2], [0, 2, 3]])
    cam = Camera.look_at((1.5, -2.0, 3.0), (0, 0, 0), width=64, height=64, fov_y=60)
    r = render_frame(scene.to_core(), cam, RenderOptions(algorithm=algorithm, samples=samples))
    inside = r.rgba[..., 3] == 1
    assert inside.sum() > 500 and set(np.unique(r.prim_id[inside])) == {0, 1}
    assert len(np.unique(r.rgba[inside][:, :3], axis=0)) == 1


@pytest.mark.parametrize("scale", [1.0, 1e10, 1e20])
def test_a_huge_face_is_shaded_as_a_small_one_in_every_algorithm(scale):
    # Shading in float overflowed: past edges of about 4e9 the face looked edge-on (ambient
    # only), past about 2e19 the z-buffers wrote NaN colors and tiling refused the scene.
    s = scale
    pos = np.array([[-s, -s, -s], [s, -s, -s], [0, s, -s]], np.float32)
    core = single_mesh_scene(pos, [[0, 1, 2]]).to_core()
    cam = Camera.look_at((0, 0, 0), (0, 0, -1), fov_y=60, near=0.01 * s, far=10 * s, width=33, height=33)
    for algorithm in ("zbuffer", "hzb", "tiling"):
        r = render_frame(core, cam, RenderOptions(algorithm=algorithm, samples=1))
        assert np.isfinite(r.rgba).all()
        # Color 0.8 at ambient 0.2 and a cosine of 3 / sqrt(10) to the centroid.
        assert r.rgba[16, 16, :3] == pytest.approx([0.8 * (0.2 + 0.8 * 3 / np.sqrt(10))] * 3, abs=1e-5), algorithm
