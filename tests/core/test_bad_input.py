"""Bad input raises ValueError with a clear message and never crashes."""

from __future__ import annotations

import numpy as np
import pytest

from renderer.camera import Camera
from renderer.render import RenderOptions, render_window
from renderer.scene import Scene, single_mesh_scene

TRI = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], np.float32)


def test_non_finite_vertices():
    for bad in (np.nan, np.inf):
        pos = TRI.copy()
        pos[1, 2] = bad
        with pytest.raises(ValueError, match="vertex 1 is not finite"):
            single_mesh_scene(pos, [[0, 1, 2]]).to_core()


def test_indices_out_of_range():
    with pytest.raises(ValueError, match=r"indices must lie in 0..2 \(the vertices\), got 7"):
        single_mesh_scene(TRI, [[0, 1, 7]])  # refused as the arrays are read (hiviz inspect)
    s = single_mesh_scene(TRI, [[0, 1, 2]])
    s.prototypes[0].indices[0, 2] = 7  # past Python's check: the core's own
    with pytest.raises(ValueError, match="vertex index 7 out of range"):
        s.to_core()


def test_material_and_prototype_out_of_range():
    with pytest.raises(ValueError, match=r"material_ids must lie in 0..0 \(the colors\), got 3"):
        single_mesh_scene(TRI, [[0, 1, 2]], material_ids=[3])
    m = single_mesh_scene(TRI, [[0, 1, 2]])
    m.prototypes[0].material_ids[0] = 3
    with pytest.raises(ValueError, match="material 3 out of range"):
        m.to_core()
    s = single_mesh_scene(TRI, [[0, 1, 2]])
    s.instance_prototypes = np.array([4], np.uint32)
    with pytest.raises(ValueError, match="prototype 4 out of range"):
        s.to_core()
    s = single_mesh_scene(TRI, [[0, 1, 2]])
    s.instance_transforms[0, 0, 0] = np.nan
    with pytest.raises(ValueError, match="non-finite transform"):
        s.to_core()


def test_bad_shapes():
    s = single_mesh_scene(TRI, [[0, 1, 2]])
    s.prototypes[0].positions = np.zeros((3, 2), np.float32)
    with pytest.raises(ValueError, match=r"positions must have shape \(n, 3\)"):
        s.to_core()
    s = single_mesh_scene(TRI, [[0, 1, 2]])
    s.instance_transforms = np.zeros((1, 4, 4), np.float32)
    with pytest.raises(ValueError, match=r"instance_transforms must have shape"):
        s.to_core()


@pytest.mark.parametrize("kwargs,message", [
    ({"near": 1.0, "far": 1.0}, "near must be < far"),
    ({"near": 2.0, "far": 1.0}, "near must be < far"),
    ({"near": 0.0}, "near must be > 0"),
    ({"fov_y": 0.0}, r"fov_y must be in \(0, 180\)"),
    ({"fov_y": 180.0}, r"fov_y must be in \(0, 180\)"),
    ({"fov_y": float("nan")}, r"fov_y must be in \(0, 180\)"),
])
def test_impossible_cameras(kwargs, message):
    base = {"fov_y": 50.0, "near": 0.1, "far": 100.0}
    base.update(kwargs)
    cam = Camera((0.0, 0.0, 5.0), ((1, 0, 0), (0, 1, 0), (0, 0, 1)), base["fov_y"], base["near"], base["far"], 32, 32)
    with pytest.raises(ValueError, match=message):
        cam.to_core()


def test_non_rotation_camera():
    cam = Camera((0.0, 0.0, 5.0), ((1, 0, 0), (0, 1, 0), (0, 0, -1)), 50.0, 0.1, 100.0, 32, 32)
    with pytest.raises(ValueError, match="reflection"):
        cam.to_core()


def test_empty_and_outside_windows():
    core = single_mesh_scene(TRI, [[0, 1, 2]]).to_core()
    cam = Camera.look_at((0, 0, 5), (0, 0, 0), width=64, height=64)
    for window in [(0, 0, 0, 10), (0, 0, 10, 0), (60, 0, 10, 10), (-1, 0, 4, 4)]:
        with pytest.raises(ValueError, match="window"):
            render_window(core, cam, window, RenderOptions())
    with pytest.raises(ValueError, match="samples"):
        render_window(core, cam, (0, 0, 8, 8), RenderOptions(samples=9))
    with pytest.raises(ValueError, match="unknown algorithm"):
        render_window(core, cam, (0, 0, 8, 8), RenderOptions(algorithm="raytrace"))


def test_empty_scene_renders_background():
    empty = Scene([], np.zeros(0, np.uint32), np.zeros((0, 3, 4), np.float32), np.zeros((0, 3), np.float32),
                  np.zeros(0, bool))
    core = empty.to_core()
    cam = Camera.look_at((0, 0, 5), (0, 0, 0), width=16, height=8)
    for alg in ("zbuffer", "hzb"):
        r = render_window(core, cam, (0, 0, 16, 8), RenderOptions(algorithm=alg, background=(0.1, 0.2, 0.3, 1.0)))
        assert np.allclose(r.rgba, [0.1, 0.2, 0.3, 1.0]) and np.isinf(r.z).all()
        assert (r.prim_id == 0xFFFFFFFF).all()


def test_corrupt_octree_blob_is_refused():
    s = single_mesh_scene(TRI, [[0, 1, 2]])
    blob = s.to_core().octree_blob().copy()
    with pytest.raises(ValueError, match="magic"):
        s.to_core(octrees=np.zeros_like(blob))
    with pytest.raises(ValueError, match="truncated"):
        s.to_core(octrees=blob[:10])
    other = single_mesh_scene(np.concatenate([TRI, TRI]), [[0, 1, 2], [3, 4, 5]])
    other.prototypes.append(other.prototypes[0])
    with pytest.raises(ValueError, match="different scene"):
        other.to_core(octrees=blob)


def test_damaged_octree_blob_never_crashes():
    from renderer.render import render_frame

    rng = np.random.default_rng(0)
    pos = rng.uniform(-1, 1, (3000, 3)).astype(np.float32)
    s = single_mesh_scene(pos, np.arange(3000, dtype=np.uint32).reshape(-1, 3))
    blob = s.to_core().octree_blob()
    cam = Camera.look_at((0, 0, 4), (0, 0, 0), width=32, height=32)
    refused = 0
    for seed in range(40):
        bad = blob.copy()
        at = np.random.default_rng(seed).integers(16, len(bad), 6)
        bad[at] = np.random.default_rng(seed + 100).integers(0, 256, 6)
        try:
            core = s.to_core(octrees=bad)
        except ValueError:
            refused += 1
            continue
        render_frame(core, cam, RenderOptions())  # accepted: it must still render safely
    assert refused > 0
