"""The walk-through and corridor cameras: valid paths, at eye height, never inside geometry."""

import numpy as np
import pytest

from renderer.camera_path import camera_at, parse_camera_path
from renderer.scenes import office
from renderer.scenes.office import corridor_camera, eye_clearance, walkthrough_path


def _dense(path: dict, factor: int = 4) -> list[np.ndarray]:
    """Eye positions between frames too: the same keys sampled at `factor` x the frame rate."""
    dense = dict(path, fps=path["fps"] * factor,
                 frames=[path["frames"][0] * factor, path["frames"][1] * factor])
    parsed = parse_camera_path(dense)
    return [np.array(camera_at(parsed, f, 64, 64).position) for f in parsed.frame_range()]


def _part_boxes(module):
    """Axis-aligned bounds of each part's triangles: a superset of every convex part."""
    boxes = []
    for part in module.parts:
        p = module.positions[module.indices[part.tri_start:part.tri_end]].reshape(-1, 3)
        boxes.append((p.min(axis=0), p.max(axis=0)))
    return np.array(boxes)


@pytest.mark.parametrize("n", [1, 2, 3, 33])
def test_walkthrough_is_a_valid_path_at_eye_height(n):
    raw = walkthrough_path(n)
    path = parse_camera_path(raw)
    assert raw["version"] == 1 and raw["interpolation"] == "catmull-rom"
    assert list(path.frame_range()) == list(range(48)) and path.fps == 24
    for frame in path.frame_range():
        cam = camera_at(path, frame, 512, 512)
        assert cam.fov_y == pytest.approx(60)
        assert cam.far > office.MODULE_SIZE * n  # sees across the whole block
        # Eye 1.7 m above the middle floor of the block.
        assert cam.position[1] == pytest.approx(
            ((n - 1) // 2) * office.MODULE_HEIGHT + office.FLOOR_Y + office.EYE_HEIGHT)
        forward = -np.array(cam.rotation)[:, 2]
        assert forward[0] > 0.8  # looking down the corridor, deep into the block


@pytest.mark.parametrize("n", [1, 2, 3, 33])
def test_walkthrough_never_enters_geometry(module, n):
    eyes = np.array(_dense(walkthrough_path(n)))
    assert len(eyes) > 150
    lo, hi = eyes.min(axis=0), eyes.max(axis=0)
    assert (lo >= 0).all() and (hi[[0, 2]] <= n * office.MODULE_SIZE).all()  # inside the block
    assert hi[0] - lo[0] > 8.0  # it walks, through more than half a module
    near = 0.1
    assert eye_clearance(eyes).min() > 3 * near
    # Independent of the part planes: outside every part's bounding box, with the near distance.
    local = np.mod(eyes, [office.MODULE_SIZE, office.MODULE_HEIGHT, office.MODULE_SIZE])
    boxes = _part_boxes(module)
    inside = ((local[:, None, :] > boxes[None, :, 0] - near)
              & (local[:, None, :] < boxes[None, :, 1] + near)).all(axis=2)
    assert not inside.any()
    # Standing on the floor, not over a stairwell.
    assert not any(office._in_hole(x, z) for x, _, z in local)


def test_clearance_sees_geometry():
    column_x, column_z = office.COLUMN_SITES[4]
    eye_y = office.FLOOR_Y + office.EYE_HEIGHT
    inside_column = [column_x, eye_y, column_z]
    in_a_neighbour = [office.MODULE_SIZE * 2 + column_x, eye_y + office.MODULE_HEIGHT, column_z]
    in_the_slab = [3.5, office.SLAB_THICKNESS / 2, 3.5]
    open_air = [8.0, eye_y, 8.0]
    clearance = eye_clearance(np.array([inside_column, in_a_neighbour, in_the_slab, open_air]))
    assert (clearance[:3] < 0).all() and clearance[3] > 1.0


@pytest.mark.parametrize("n", [1, 7])
def test_corridor_camera(module, n):
    raw = corridor_camera(n)
    path = parse_camera_path(raw)
    assert list(path.frame_range()) == [0]
    cam = camera_at(path, 0, 512, 512)
    assert eye_clearance(np.array([cam.position]))[0] > 0.5
    forward = -np.array(cam.rotation)[:, 2]
    assert forward[0] > 0.95 and abs(forward[2]) < 1e-6  # straight along the corridor
    local_z = cam.position[2] % office.MODULE_SIZE
    assert office.MAIN_CORRIDOR_Z[0] < local_z < office.MAIN_CORRIDOR_Z[1]


def test_walkthrough_rejects_bad_arguments():
    with pytest.raises(ValueError):
        walkthrough_path(0)
    with pytest.raises(ValueError):
        walkthrough_path(3, frames=1)
