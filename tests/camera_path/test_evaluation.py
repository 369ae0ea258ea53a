"""Cameras of a path at frames: interpolation, clamping, explicit cameras, orbits."""

import math
import subprocess
import sys

import numpy as np
import pytest

from renderer.camera_path import camera_at, orbit_path, parse_camera_path


def forward(camera):
    return -np.asarray(camera.rotation)[:, 2]  # the camera looks down its local -Z


def project(camera, point):
    """Raster coordinates (x, y) of a world point, y down, as DESIGN.md's conventions say."""
    rotation = np.asarray(camera.rotation)
    local = rotation.T @ (np.asarray(point, float) - np.asarray(camera.position))
    depth = -local[2]
    assert depth > 0
    tan_half = math.tan(math.radians(camera.fov_y) / 2)
    aspect = camera.width / camera.height
    ndc_x = local[0] / depth / (tan_half * aspect)
    ndc_y = local[1] / depth / tan_half
    return (ndc_x + 1) / 2 * camera.width, (1 - ndc_y) / 2 * camera.height


def keyed(interpolation, keys, **fields):
    return parse_camera_path(
        {"version": 1, "fps": 10, "interpolation": interpolation, "keys": keys, **fields}
    )


def k(time, position, look_at=(0, 0, 0), **extra):
    return {"time": time, "position": list(position), "look_at": list(look_at), **extra}


def test_key_frames_are_reproduced_exactly():
    path = keyed(
        "catmull-rom", [k(0, (0, 1, 5), fov_y=40), k(1, (5, 1, 0), fov_y=60), k(3, (0, 2, -5))]
    )
    camera = camera_at(path, 10, 64, 48)  # frame 10 is at t = 1 s: the second key
    assert camera.position == (5.0, 1.0, 0.0)
    assert camera.fov_y == 60.0
    assert np.allclose(forward(camera), np.array([-5, -1, 0]) / math.sqrt(26))
    assert project(camera, (0, 0, 0)) == pytest.approx((32, 24))
    assert (camera.width, camera.height) == (64, 48)


def test_linear_interpolation_and_lens():
    path = keyed(
        "linear",
        [
            k(0, (0, 0, 10), near=0.1, far=100, fov_y=30),
            k(2, (0, 0, 20), near=0.3, far=300, fov_y=90),
        ],
    )
    camera = camera_at(path, 5, 16, 16)  # t = 0.5 s, a quarter of the way
    assert camera.position == pytest.approx((0, 0, 12.5))
    assert (camera.fov_y, camera.near, camera.far) == pytest.approx((45, 0.15, 150))


def test_catmull_rom_is_smooth_through_keys_and_linear_for_lens():
    keys = [
        k(0, (0, 0, 10), fov_y=30),
        k(1, (10, 0, 10), fov_y=60),
        k(2, (10, 0, 0), fov_y=90),
        k(3, (20, 0, 0), fov_y=30),
    ]
    smooth, straight = keyed("catmull-rom", keys, fps=1000), keyed("linear", keys, fps=1000)
    # Passes through the keys, bends away from the polyline between them.
    assert camera_at(smooth, 1000, 8, 8).position == (10.0, 0.0, 10.0)
    mid_smooth = np.array(camera_at(smooth, 1250, 8, 8).position)
    mid_straight = np.array(camera_at(straight, 1250, 8, 8).position)
    assert np.linalg.norm(mid_smooth - mid_straight) > 0.5

    # The velocity is continuous across an interior key (C1), unlike the polyline's.
    def velocity(path, frame):
        return np.subtract(
            camera_at(path, frame + 1, 8, 8).position, camera_at(path, frame, 8, 8).position
        )

    assert np.allclose(velocity(smooth, 999), velocity(smooth, 1000), atol=1e-3)
    assert not np.allclose(velocity(straight, 999), velocity(straight, 1000), atol=1e-3)
    # fov is interpolated linearly even in catmull-rom paths.
    assert camera_at(smooth, 1500, 8, 8).fov_y == pytest.approx(75)


def test_two_key_catmull_rom_is_the_straight_line():
    keys = [k(0, (0, 0, 10)), k(1, (4, 2, 10))]
    for frame in range(11):
        assert camera_at(keyed("catmull-rom", keys), frame, 8, 8).position == pytest.approx(
            camera_at(keyed("linear", keys), frame, 8, 8).position
        )


def test_frames_outside_the_keys_are_clamped():
    path = keyed("catmull-rom", [k(1, (0, 0, 5)), k(2, (5, 0, 5)), k(3, (5, 0, 9))], frames=[0, 40])
    assert camera_at(path, 0, 8, 8) == camera_at(path, 10, 8, 8)
    assert camera_at(path, 40, 8, 8) == camera_at(path, 30, 8, 8)
    assert camera_at(path, 40, 8, 8).position == (5.0, 0.0, 9.0)


def test_frames_default_to_the_key_times():
    path = keyed("linear", [k(0.25, (0, 0, 5)), k(2, (5, 0, 5))])  # fps 10: frames 3..20
    assert path.frame_range() == range(3, 21)


def test_rotation_keys_slerp():
    half = math.sqrt(0.5)
    path = parse_camera_path(
        {
            "version": 1,
            "fps": 2,
            "keys": [
                {"time": 0, "position": [0, 0, 0], "rotation": [0, 0, 0, 1]},
                {"time": 1, "position": [0, 0, 0], "rotation": [0, half, 0, half]},
            ],
        }
    )  # 90 degrees about +Y
    assert np.allclose(forward(camera_at(path, 0, 8, 8)), [0, 0, -1])
    assert np.allclose(forward(camera_at(path, 2, 8, 8)), [-1, 0, 0])
    middle = forward(camera_at(path, 1, 8, 8))
    assert np.allclose(middle, [-half, 0, -half])  # 45 degrees: slerp, not lerp of matrices
    rotation = np.asarray(camera_at(path, 1, 8, 8).rotation)
    assert np.allclose(rotation.T @ rotation, np.eye(3))


def test_explicit_cameras_per_frame():
    cameras = [{"position": [i, 0, 5], "look_at": [i, 0, 0], "fov_y": 30 + i} for i in range(3)]
    path = parse_camera_path({"version": 1, "frames": [10, 12], "cameras": cameras})
    assert path.frame_range() == range(10, 13)
    assert camera_at(path, 11, 8, 8).position == (1.0, 0.0, 5.0)
    assert camera_at(path, 12, 8, 8).fov_y == 32.0
    assert camera_at(path, 99, 8, 8) == camera_at(path, 12, 8, 8)


def test_scene_camera_is_resolved_elsewhere():
    path = parse_camera_path({"version": 1, "scene_camera": "/World/Cam"})
    with pytest.raises(ValueError, match="scene"):
        path.frame_range()
    with pytest.raises(ValueError, match="/World/Cam"):
        camera_at(path, 0, 8, 8)


def test_bad_resolution():
    path = keyed("linear", [k(0, (0, 0, 5))])
    with pytest.raises(ValueError, match="resolution"):
        camera_at(path, 0, 0, 8)


def test_orbit_frames_the_bounds():
    bounds = np.array([[-3.0, 0.0, -1.0], [5.0, 2.0, 7.0]])
    path = orbit_path(bounds, frames=12, fps=24)
    assert path.frame_range() == range(12)
    assert parse_camera_path(path.model_dump_json(exclude_none=True)) == path
    corners = [[x, y, z] for x in bounds[:, 0] for y in bounds[:, 1] for z in bounds[:, 2]]
    center = bounds.mean(axis=0)
    positions = []
    for frame in path.frame_range():
        camera = camera_at(path, frame, 64, 64)
        positions.append(camera.position)
        assert project(camera, center) == pytest.approx((32, 32))
        for corner in corners:
            x, y = project(camera, corner)
            assert 0 <= x <= 64 and 0 <= y <= 64
            depth = np.dot(np.subtract(corner, camera.position), forward(camera))
            assert camera.near < depth < camera.far
    distances = np.linalg.norm(np.subtract(positions, center), axis=1)
    assert np.allclose(distances, distances[0])  # one circle around the center
    assert len({tuple(np.round(p, 6)) for p in positions}) == 12


def test_orbit_of_an_empty_scene():
    path = orbit_path(np.zeros((2, 3)), frames=3)
    assert camera_at(path, 0, 8, 8).position != (0.0, 0.0, 0.0)


def test_imports_without_the_compiled_core_or_image_libraries():
    code = (
        "import sys, renderer.camera_path; "
        "heavy = ('renderer._core', 'OpenImageIO', 'trimesh', 'pxr'); "
        "loaded = [m for m in heavy if m in sys.modules]; "
        "assert not loaded, loaded"
    )
    subprocess.run([sys.executable, "-c", code], check=True)
