"""Invalid camera paths are refused with the JSON path of every offending field."""

import json

import pytest

from renderer.camera_path import CameraPath, CameraPathError, parse_camera_path


def key(time, **overrides):
    base = {
        "time": time,
        "position": [0, 1.7, 5],
        "look_at": [0, 1.5, 0],
        "up": [0, 1, 0],
        "fov_y": 50,
        "near": 0.1,
        "far": 500,
    }
    base.update(overrides)
    return base


def path_with(keys, **fields):
    return {"version": 1, "fps": 24, "frames": [0, 47], "keys": keys, **fields}


def errors_of(data):
    with pytest.raises(CameraPathError) as info:
        parse_camera_path(data)
    return info.value.errors, str(info.value)


def test_design_example_parses():
    text = """{"version": 1, "fps": 24, "frames": [0, 47], "interpolation": "catmull-rom",
     "keys": [{"time": 0.0, "position": [0, 1.7, 5], "look_at": [0, 1.5, 0], "up": [0, 1, 0],
               "fov_y": 50, "near": 0.1, "far": 500},
              {"time": 2.0, "position": [4, 1.7, 1], "look_at": [0, 1.5, 0], "up": [0, 1, 0],
               "fov_y": 50, "near": 0.1, "far": 500}]}"""
    path = parse_camera_path(text)
    assert isinstance(path, CameraPath)
    assert path.frame_range() == range(48)
    assert path.interpolation == "catmull-rom"
    assert parse_camera_path(path.model_dump_json(exclude_none=True)) == path


def test_fov_out_of_range_names_the_key():
    keys = [key(0), key(1), key(2), key(3, fov_y=180)]
    errors, message = errors_of(path_with(keys))
    assert errors == [("keys[3].fov_y", "must be in (0, 180)")]
    assert "keys[3].fov_y: must be in (0, 180)" in message


@pytest.mark.parametrize("near, far", [(1.0, 1.0), (2.0, 1.0)])
def test_near_not_before_far(near, far):
    errors, _ = errors_of(path_with([key(0, near=near, far=far)]))
    assert errors == [("keys[0].far", f"must be greater than near ({near:g})")]


def test_non_positive_near():
    errors, _ = errors_of(path_with([key(0, near=0)]))
    assert errors == [("keys[0].near", "must be > 0")]


def test_times_must_increase():
    errors, _ = errors_of(path_with([key(0), key(1), key(1), key(0.5)]))
    assert errors == [
        ("keys[2].time", "must be greater than keys[1].time (1)"),
        ("keys[3].time", "must be greater than keys[2].time (1)"),
    ]


def test_non_finite_numbers_from_python_and_from_json_text():
    errors, _ = errors_of(path_with([key(0, position=[0, float("nan"), 1])]))
    assert [p for p, _ in errors] == ["keys[0].position[1]"]
    text = json.dumps(path_with([key(0), key(1, fov_y=float("inf"))]))
    assert "Infinity" in text
    errors, _ = errors_of(text)
    assert [p for p, _ in errors] == ["keys[1].fov_y"]


def test_degenerate_look_at():
    errors, _ = errors_of(path_with([key(0, look_at=[0, 1.7, 5])]))
    assert errors == [("keys[0].look_at", "must differ from position")]
    errors, _ = errors_of(path_with([key(0, position=[0, 0, 0], look_at=[0, 3, 0], up=[0, 2, 0])]))
    assert errors == [
        ("keys[0].up", "must not be parallel to the view direction (look_at - position)")
    ]
    errors, _ = errors_of(path_with([key(0, up=[0, 0, 0])]))
    assert errors == [("keys[0].up", "must not be zero")]


def test_interpolation_through_the_look_at_point_is_refused():
    # Both keys are fine, but halfway the camera stands on its own look-at point.
    keys = [
        key(0, position=[0, 0, 5], look_at=[0, 0, 0]),
        key(1, position=[0, 0, -5], look_at=[0, 0, 0]),
    ]
    errors, _ = errors_of(path_with(keys, frames=[0, 24]))
    assert errors == [
        (
            "keys",
            "frame 12 (time 0.5 s): the interpolated camera's look_at must differ from position",
        )
    ]


def test_rotation_keys():
    assert parse_camera_path(
        path_with([{"time": 0, "position": [0, 0, 0], "rotation": [0, 0, 0, 1]}])
    )
    errors, _ = errors_of(path_with([{"time": 0, "position": [0, 0, 0], "rotation": [0, 0, 0, 2]}]))
    assert errors == [
        ("keys[0].rotation", "must be a unit quaternion [x, y, z, w] (its norm is 2)")
    ]
    errors, _ = errors_of(path_with([key(0, rotation=[0, 0, 0, 1])]))
    assert errors == [("keys[0].rotation", "give either rotation or look_at (and up), not both")]
    errors, _ = errors_of(
        path_with([key(0), {"time": 1, "position": [0, 0, 0], "rotation": [0, 0, 0, 1]}])
    )
    assert errors == [
        ("keys[1].rotation", "all keys must orient the camera the same way (keys[0] gives look_at)")
    ]
    errors, _ = errors_of(path_with([{"time": 0, "position": [0, 0, 0]}]))
    assert errors == [("keys[0].look_at", "give look_at (and up) or rotation")]


def test_every_error_is_listed_at_once():
    keys = [key(0, fov_y=0), key(1, near=5, far=1, position=[1, 2]), key(2, lookat=[0, 0, 0])]
    errors, message = errors_of(path_with(keys, fps=-1, interpolation="cubic"))
    paths = [p for p, _ in errors]
    assert paths == [
        "fps",
        "interpolation",
        "keys[0].fov_y",
        "keys[1].position[2]",
        "keys[1].far",
        "keys[2].lookat",
    ]
    for p in paths:
        assert f"\n{p}: " in message


def test_form_of_the_path():
    errors, _ = errors_of({"version": 1})
    assert errors == [("keys", "give keys, cameras or scene_camera")]
    errors, _ = errors_of({"version": 1, "keys": [key(0)], "scene_camera": "/World/Cam"})
    assert errors == [
        ("scene_camera", "give only one of keys, cameras and scene_camera (keys is given)")
    ]
    errors, _ = errors_of({"version": 1, "keys": []})
    assert errors == [("keys", "must hold at least one key")]
    errors, _ = errors_of({"version": 2, "keys": [key(0)]})
    assert [p for p, _ in errors] == ["version"]
    errors, _ = errors_of({"keys": [key(0)]})
    assert errors == [("version", "Field required")]
    errors, _ = errors_of(path_with([key(0)], frames=[10, 3]))
    assert errors == [("frames[1]", "must be >= frames[0] (10)")]
    errors, _ = errors_of(path_with([key(0)], frames=[-1, 3]))
    assert errors == [("frames[0]", "must be in [0, 10000000]")]
    errors, _ = errors_of(path_with([key(0)], frames=[0.5, 3]))
    assert [p for p, _ in errors] == ["frames[0]"]
    camera = {k: v for k, v in key(0).items() if k != "time"}
    errors, _ = errors_of({"version": 1, "frames": [0, 2], "cameras": [camera] * 2})
    assert errors == [("cameras", "holds 2 cameras but frames [0, 2] has 3")]
    errors, _ = errors_of({"version": 1, "scene_camera": "  "})
    assert errors == [("scene_camera", "must not be empty")]


def test_bad_json_text_and_wrong_top_level_type():
    errors, _ = errors_of('{"version": 1,')
    assert errors[0][0] == "$" and "not valid JSON" in errors[0][1]
    errors, _ = errors_of("[1, 2]")
    assert errors[0][0] == "$"
    errors, _ = errors_of("[" * 100_000 + "]" * 100_000)  # was a RecursionError traceback
    assert errors == [("$", "not valid JSON: nested too deeply")]


def test_numbers_as_strings_are_refused():
    errors, _ = errors_of(path_with([key(0, fov_y="50")]))
    assert [p for p, _ in errors] == ["keys[0].fov_y"]


def test_error_is_a_value_error():
    with pytest.raises(ValueError):
        parse_camera_path({"version": 1})


def test_numbers_that_overflow_are_refused_with_the_field():
    """Finite inputs whose arithmetic overflows: key times x fps past any frame number
    (floor(inf) raised OverflowError, not a validation error), a look_at 2e308 from its
    position (the direction came out NaN and passed the up-vector check)."""
    key = {"position": [0, 1.7, 5], "look_at": [0, 1.5, 0]}
    with pytest.raises(CameraPathError, match="reach outside frames 0 to"):
        parse_camera_path({"version": 1, "fps": 24, "keys": [{**key, "time": 0.0},
                                                             {**key, "time": 1e308}]})
    with pytest.raises(CameraPathError, match="frames.*must be in"):
        parse_camera_path({"version": 1, "frames": [0, 2**63], "keys": [{**key, "time": 0.0}]})
    with pytest.raises(CameraPathError, match="distance overflows"):
        parse_camera_path({"version": 1, "cameras": [
            {"position": [1e308, 0, 0], "look_at": [-1e308, 0, 0]}]})


def test_keys_before_time_zero_cover_frames_from_zero():
    """The frame cap must not refuse a first key far before 0 (its frames start at 0)."""
    key = {"position": [0, 1.7, 5], "look_at": [0, 1.5, 0]}
    path = parse_camera_path({"version": 1, "fps": 24, "keys": [{**key, "time": -500000.0},
                                                              {**key, "time": 2.0}]})
    assert path.frame_range() == range(49)
    with pytest.raises(CameraPathError, match="reach outside"):
        parse_camera_path({"version": 1, "fps": 24, "keys": [{**key, "time": -1e308},
                                                             {**key, "time": 2.0}]})
