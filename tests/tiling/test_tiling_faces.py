"""Tiling faces (renderer/core/src/faces.h) covers exactly the samples of their triangles: whole
where that holds, as their triangles where it does not (clipped, straddling the far plane)."""

from __future__ import annotations

import numpy as np
import pytest

from renderer.camera import Camera
from renderer.render import NO_HIT, RenderOptions, render_frame
from renderer.scene import Prototype, Scene, single_mesh_scene


def quad_grid(n: int, size: float, z: float, materials: int):
    """n x n unit quads (two triangles each, consecutive ids) in the plane z, centered; quad q
    has material q % materials."""
    xs = (np.arange(n + 1) - n / 2) * size
    gx, gy = np.meshgrid(xs, xs)
    pos = np.stack([gx.ravel(), gy.ravel(), np.full(gx.size, z)], 1).astype(np.float32)
    idx, mats = [], []
    for j in range(n):
        for i in range(n):
            a, b = j * (n + 1) + i, j * (n + 1) + i + 1
            c, d = b + n + 1, a + n + 1
            idx += [[a, b, c], [a, c, d]]
            mats += [(j * n + i) % materials] * 2
    colors = np.random.default_rng(3).uniform(0.2, 1.0, (materials, 3)).astype(np.float32)
    return pos, np.array(idx, np.uint32), np.array(mats, np.uint32), colors


def test_faces_show_their_triangles_ids_and_depths_even_on_their_vertices():
    # fov 90, depth 1, 128 pixels: a vertex at x = (k + 0.5) / 64 - 1 projects onto the center
    # of pixel k, the point sample. A face's edges own a sample on its vertex exactly when one of
    # its triangles does (FaceHit), and each sample shows its own triangle's id and depth.
    pos, idx, mats, colors = quad_grid(16, 1.0, -1.0, materials=7)
    # A sheared grid (edges in many directions), every vertex on a pixel center.
    i, j = pos[:, 0] + 8, pos[:, 1] + 8
    px, py = 24.5 + 5 * i - 1 * j, 110.5 - 2 * i - 5 * j
    pos[:, 0], pos[:, 1] = (px - 64) / 64, (64 - py) / 64
    core = single_mesh_scene(pos, idx, mats, colors).to_core()
    assert core.build_info["faces"] == 256
    cam = Camera.look_at((0, 0, 0), (0, 0, -1), fov_y=90, near=0.01, far=10, width=128, height=128)
    ref = render_frame(core, cam, RenderOptions(algorithm="zbuffer", samples=1))
    got = render_frame(core, cam, RenderOptions(algorithm="tiling", samples=1))
    assert np.array_equal(got.prim_id, ref.prim_id)
    assert np.array_equal(got.rgba, ref.rgba) and np.array_equal(got.z, ref.z)
    assert got.stats["prims_tiled"] == 256 and got.stats["faces_split"] == 0


@pytest.mark.parametrize("samples", [1, 64])
def test_faces_clipped_by_the_near_plane_or_beyond_the_far_plane_match_the_zbuffer(samples):
    # A floor of quads seen from just above it: near quads cross the near plane, far ones the
    # far plane; they are drawn as their triangles, the rest whole.
    pos, idx, mats, colors = quad_grid(40, 1.0, 0.0, materials=5)
    pos = pos[:, [0, 2, 1]].copy()  # the grid as a floor, y = 0, facing +y
    idx = idx[:, [0, 2, 1]].copy()
    core = single_mesh_scene(pos, idx, mats, colors).to_core()
    cam = Camera.look_at((0.3, 0.4, 0.2), (3.0, 0.0, -15.0), fov_y=70, near=0.5, far=14, width=160, height=120)
    ref = render_frame(core, cam, RenderOptions(algorithm="zbuffer", samples=samples))
    got = render_frame(core, cam, RenderOptions(algorithm="tiling", samples=samples))
    assert got.stats["faces_split"] > 0 and got.stats["prims_tiled"] > got.stats["faces_split"]
    assert ref.rgba[..., 3].min() == 0 and ref.rgba[..., 3].max() == 1
    assert np.array_equal(got.rgba[..., 3], ref.rgba[..., 3])  # coverage exact
    if samples == 1:
        assert np.array_equal(got.prim_id, ref.prim_id)
        assert np.array_equal(got.rgba, ref.rgba) and np.array_equal(got.z, ref.z)
    else:
        # (Ids are compared point sampled: at 64 samples tiling's are the covered sample's
        # nearest the pixel center, the z-buffer's its nearest sample's.)
        assert np.abs(got.rgba - ref.rgba).max() <= 2 / 255


def test_a_face_planar_only_within_tolerance_is_ordered_and_drawn():
    # One face (its fourth vertex 1.2e-6 off the first triangle's plane, within the faces'
    # tolerance of 1e-6 of their size) but off it by more than the BSP's plane tolerance: the
    # splitter's own face must still be placed in its node (the build used to recurse forever).
    pos = np.array([[0, 0, 0], [1, 0.8, 0], [1, 1, 0], [0, 0.2, 1.2e-6]], np.float32)
    core = single_mesh_scene(pos - [0.5, 0.5, 3.0], [[0, 1, 2], [0, 2, 3]]).to_core()
    assert core.build_info["faces"] == 1
    cam = Camera.look_at((0, 0, 0), (0, 0, -1), fov_y=40, near=0.1, far=10, width=64, height=64)
    ref = render_frame(core, cam, RenderOptions(algorithm="zbuffer", samples=1))
    got = render_frame(core, cam, RenderOptions(algorithm="tiling", samples=1))
    assert ref.rgba[..., 3].sum() > 100
    assert np.array_equal(got.prim_id, ref.prim_id) and np.array_equal(got.rgba, ref.rgba)


def edge_on_cards(n: int, offset: float, seed: int):
    """n x n small quads (every third a sliver, 40 times narrower) in front of an eye at
    (offset, 0, 0) looking down -Z, each turned to within 6 degrees (half of them 0.03) of
    edge-on to the eye, some seen from the front and some from behind. Returns the positions,
    the triangles and, per quad, the cosine between its normal and the direction to the eye."""
    rng = np.random.default_rng(seed)
    eye = np.array([offset, 0.0, 0.0])
    pos, idx, cosines = [], [], []
    for j in range(n):
        for i in range(n):
            c = eye + np.array([(i - n / 2 + 0.5) * 0.2, (j - n / 2 + 0.5) * 0.2, -3.0])
            d = (eye - c) / np.linalg.norm(eye - c)
            side = np.cross(d, [0.0, 1.0, 0.0])
            side /= np.linalg.norm(side)
            up = np.cross(side, d)
            tilt = np.radians(rng.uniform(-6, 6) * rng.choice([1, 0.005]))  # the normal's angle from edge-on
            normal = np.cos(tilt) * side + np.sin(tilt) * d
            u = np.cross(normal, up)  # in the card's plane, with up
            w, h = (0.002 if (i + j) % 3 == 0 else 0.08), 0.08
            k = len(pos)
            pos += [c - w * u - h * up, c + w * u - h * up, c + w * u + h * up, c - w * u + h * up]
            quad = [[k, k + 1, k + 2], [k, k + 2, k + 3]]
            if np.dot(np.cross(pos[k + 1] - pos[k], pos[k + 2] - pos[k]), normal) < 0:
                quad = [[a, c_, b] for a, b, c_ in quad]  # counter-clockwise about `normal`
            idx += quad
            cosines.append(np.dot(normal, d))
    return np.array(pos), np.array(idx, np.uint32), np.array(cosines)


def card_scene(case: str):
    """The cards as one mesh (at the origin, or 5000 units out), or as an instance of a
    prototype: mirrored, rotated and scaled 2.5 times (a similarity), or sheared."""
    offset = 5000.0 if case == "far" else 0.0
    pos, idx, cosines = edge_on_cards(24, offset, seed=5)
    mats = np.arange(len(idx), dtype=np.uint32) // 2 % 7
    colors = np.random.default_rng(1).uniform(0.2, 1.0, (7, 3)).astype(np.float32)
    eye = (offset, 0.0, 0.0)
    if case in ("origin", "far"):
        return single_mesh_scene(pos.astype(np.float32), idx, mats, colors).to_core(), eye, cosines
    if case == "similar":
        a, b = np.radians(30), np.radians(-50)
        rz = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
        rx = np.array([[1, 0, 0], [0, np.cos(b), -np.sin(b)], [0, np.sin(b), np.cos(b)]])
        linear = 2.5 * rz @ rx @ np.diag([1.0, -1.0, 1.0])  # a mirror too
    else:
        linear = np.array([[1.0, 0.4, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 2.0]])
    xf = np.zeros((1, 3, 4), np.float32)
    xf[0, :, :3], xf[0, :, 3] = linear, (0.5, -0.25, -1.0)
    local = (pos - xf[0, :, 3].astype(np.float64)) @ np.linalg.inv(linear).T
    proto = Prototype(local.astype(np.float32), idx, mats)
    scene = Scene([proto], np.array([0], np.uint32), xf, colors, np.zeros(7, bool))
    return scene.to_core(), eye, cosines


@pytest.mark.parametrize("case", ["origin", "far", "similar", "sheared"])
def test_faces_seen_nearly_edge_on_are_culled_as_the_zbuffer_culls_them(case):
    # Tiling culls a face seen clearly from behind before setting it up (tiling.cpp
    # clearly_back_facing); every face nearer to edge-on, or too small for its coordinates'
    # float steps, or in an instance whose transform does not keep angles, goes through the
    # pipeline's own camera-space test. Either way the same samples are drawn as the z-buffer
    # draws, point sampled and at 64 samples (where slivers between pixel centers show).
    core, eye, cosines = card_scene(case)
    cam = Camera.look_at(eye, (eye[0], 0, -1), fov_y=90, near=0.01, far=10, width=256, height=256)
    for samples in (1, 64):
        ref = render_frame(core, cam, RenderOptions(algorithm="zbuffer", samples=samples))
        got = render_frame(core, cam, RenderOptions(algorithm="tiling", samples=samples))
        assert np.array_equal(got.rgba[..., 3], ref.rgba[..., 3])  # the same samples covered
        if samples == 1:
            assert (ref.prim_id != NO_HIT).sum() > 100  # the front faces show (as slivers)
            assert np.array_equal(got.prim_id, ref.prim_id)
            assert np.array_equal(got.rgba, ref.rgba) and np.array_equal(got.z, ref.z)
    culled_early = got.stats["faces_culled_early"]
    assert culled_early == got.stats["prims_considered"] - got.stats["prims_in_frustum"]  # all lie in the frustum
    if case in ("origin", "similar"):
        # at least every face seen from behind beyond the margin's widest here (a cosine of 0.05)
        assert culled_early >= (cosines < -0.05).sum() > 50
    else:
        assert culled_early == 0  # far: float steps too coarse for 0.16-unit faces; sheared: angles not kept


@pytest.mark.parametrize("samples", [1, 64])
def test_a_bsp_cut_clipped_by_a_near_plane_close_to_the_eye_stays_on_its_line(samples):
    # Two triangles that cross: the BSP cuts one along the other's plane, and the cut's segment
    # runs past the frame and through a near plane 0.0008 from the eye. Anchored at its clipped
    # end (near the guard band, 2^18 pixels out), the cut's rounded direction put the line up
    # to 2 pixels off, and tiling showed the farther triangle in a band along the crossing.
    tris = np.array([[[-4.1740, 2.5802, -5.1024], [5.3810, 1.6004, -0.0138], [0.0975, -5.4104, -0.5987]],
                     [[-0.4350, 2.7822, 4.1614], [1.5506, 3.5061, 1.5008], [0.4059, 0.2983, -6.4665]]],
                    np.float32)
    rotation = ((0.8690722143052321, -0.014402879743475776, -0.49447552353751106),
                (0.0, 0.9995760615222545, -0.029115240539241846),
                (0.49468523964496924, 0.02530324656546837, 0.8687037811536488))
    core = Scene([Prototype(tris.reshape(-1, 3), np.arange(6, dtype=np.uint32).reshape(2, 3), np.zeros(2, np.uint32))],
                 np.zeros(1, np.uint32), np.eye(3, 4, dtype=np.float32)[None].copy(),
                 np.array([[0.8, 0.5, 0.3]], np.float32), np.array([True])).to_core()  # double-sided
    assert core.tiling_info["cuts"] > 0
    for near in (0.0008, 0.01):
        cam = Camera((0.0, 0.0, 0.0), rotation, 65.5, near, 32.7, 171, 54)
        ref = render_frame(core, cam, RenderOptions(algorithm="zbuffer", samples=samples))
        got = render_frame(core, cam, RenderOptions(algorithm="tiling", samples=samples))
        assert (ref.prim_id != NO_HIT).sum() > 2000
        if samples == 1:
            assert np.array_equal(got.prim_id, ref.prim_id), (near, int((got.prim_id != ref.prim_id).sum()))
        # (At 64 samples a pixel's id is its sample nearest the center in tiling, its nearest
        # sample in depth in the z-buffer: they differ along the crossing. Colors do not.)
        assert np.abs(got.rgba - ref.rgba).max() < 2 / 255, near
