"""Scene cameras become camera paths (schema version 1) whose samples match the authored ones."""

from __future__ import annotations

import math

import numpy as np
from pxr import Gf, Usd, UsdGeom

from renderer.camera_path import camera_at, parse_camera_path
from renderer.ingest import load_scene_file
from tests.ingest.hostile import gltf_document, write_glb


def test_usd_animated_camera_matches_pxr_samples(data):
    path = data / "openusd/testUsdAbcCamera/testShotFlattened.usd"
    scene = load_scene_file(path)
    cam_path = scene.cameras["/World/main_cam"]
    parsed = parse_camera_path(cam_path)
    stage = Usd.Stage.Open(str(path))
    cam = UsdGeom.Camera(stage.GetPrimAtPath("/World/main_cam"))
    assert cam_path["frames"] == [1, 20] and cam_path["fps"] == stage.GetTimeCodesPerSecond()
    for frame in (1, 7, 20):
        m = np.array(cam.ComputeLocalToWorldTransform(Usd.TimeCode(frame))).T
        x, y, z = m[:3, 3] * 0.01  # centimeters -> meters, then Z-up -> Y-up
        got = camera_at(parsed, frame, 64, 64)
        np.testing.assert_allclose(got.position, [x, z, -y], atol=1e-6)
        fov = cam.GetCamera(Usd.TimeCode(frame)).GetFieldOfView(Gf.Camera.FOVVertical)
        assert math.isclose(got.fov_y, fov, rel_tol=1e-9)
        # The camera looks down its -Z: after Z-up -> Y-up, world view direction (vx, vz, -vy).
        v = -m[:3, 2] / np.linalg.norm(m[:3, 2])
        view = -np.asarray(got.rotation)[:, 2]
        np.testing.assert_allclose(view, [v[0], v[2], -v[1]], atol=1e-6)


def test_usd_static_camera_is_one_frame(data):
    scene = load_scene_file(data / "usd-wg/SubdivisionSurfaces/Creases_SpinningPyramids.usda")
    (name, path), = scene.cameras.items()
    assert name == "/World/Camera" and len(path["cameras"]) == 1


def _animated_camera_glb(tmp_path, rots=None):
    doc, blob = gltf_document(None)
    times = np.array([0.0, 1.0], np.float32)
    trans = np.array([[0, 0, 5], [10, 0, 5]], np.float32)
    s = math.sin(math.pi / 4)
    if rots is None:
        rots = np.array([[0, 0, 0, 1], [0, s, 0, s]], np.float32)  # 0 -> 90 degrees about +Y
    extra = times.tobytes() + trans.tobytes() + rots.tobytes()
    base = len(blob)
    for i, (offset, length, kind, count) in enumerate([(0, 8, "SCALAR", 2), (8, 24, "VEC3", 2),
                                                       (32, 32, "VEC4", 2)]):
        doc["bufferViews"].append({"buffer": 0, "byteOffset": base + offset, "byteLength": length})
        doc["accessors"].append({"bufferView": 2 + i, "componentType": 5126, "count": count,
                                 "type": kind})
    doc["buffers"][0]["byteLength"] = base + len(extra)
    doc["nodes"] = [{"mesh": 0}, {"translation": [0, 1, 0], "children": [2]},
                    {"camera": 0, "name": "shotcam"}]
    doc["scenes"] = [{"nodes": [0, 1]}]
    doc["cameras"] = [{"type": "perspective", "name": "lens",
                       "perspective": {"yfov": math.radians(40), "znear": 0.05, "zfar": 200,
                                       "aspectRatio": 1.5}}]
    doc["animations"] = [{"samplers": [{"input": 2, "output": 3}, {"input": 2, "output": 4}],
                          "channels": [{"sampler": 0, "target": {"node": 2, "path": "translation"}},
                                       {"sampler": 1, "target": {"node": 2, "path": "rotation"}}]}]
    return write_glb(tmp_path / "cam.glb", doc, blob + extra)


def test_gltf_camera_animation_is_sampled_at_fps(tmp_path):
    scene = load_scene_file(_animated_camera_glb(tmp_path), fps=24)
    cam_path = scene.cameras["lens"]
    parsed = parse_camera_path(cam_path)
    assert cam_path["frames"] == [0, 24]
    for frame, pos, angle in ((0, [0, 1, 5], 0.0), (12, [5, 1, 5], 45.0), (24, [10, 1, 5], 90.0)):
        cam = camera_at(parsed, frame, 64, 64)
        np.testing.assert_allclose(cam.position, pos, atol=1e-5)
        view = -np.asarray(cam.rotation)[:, 2]  # yaw about +Y turns -Z towards -X
        a = math.radians(angle)
        np.testing.assert_allclose(view, [-math.sin(a), 0, -math.cos(a)], atol=1e-5)
        assert math.isclose(cam.fov_y, 40.0) and cam.near == 0.05 and cam.far == 200


def test_gltf_camera_with_a_zero_rotation_key_is_skipped_with_a_warning(tmp_path):
    """A zero quaternion key refused the whole scene ("LinAlgError: SVD did not converge");
    other unusable cameras are skipped with a warning, and so is this one."""
    s = math.sin(math.pi / 4)
    rots = np.array([[0, 0, 0, 0], [0, s, 0, s]], np.float32)
    scene = load_scene_file(_animated_camera_glb(tmp_path, rots), fps=24)
    assert scene.triangle_count == 12 and not scene.cameras
    assert any(w.startswith("camera 'lens': no view direction at frame") for w in scene.warnings)


def test_gltf_static_camera_and_orthographic_skip(data):
    scene = load_scene_file(data / "gltf-khronos/Cameras/Cameras.gltf")
    assert len(scene.cameras) == 1
    assert any("orthographic" in w for w in scene.warnings)
