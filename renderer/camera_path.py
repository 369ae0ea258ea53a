"""Camera paths, schema version 1 (DESIGN.md "Camera paths"): validation and evaluation.

A path is one of three forms:
- `keys`: keyframes (times in seconds) interpolated `linear`ly or by `catmull-rom`;
- `cameras`: one explicit camera per frame of `frames`;
- `scene_camera`: the name of a camera found in the scene (resolved by whoever holds the scene).

Frame f is at time f / fps; times outside the keys are clamped to the first or last key.
Interpolation: positions and look-at points linearly or by Catmull-Rom (below); `up`, `fov_y`,
`near` and `far` linearly; `rotation` quaternions ([x, y, z, w], camera-to-world) by slerp.
All keys of a path orient the camera the same way (all `look_at`, or all `rotation`), so every
segment interpolates like quantities.

Catmull-Rom on non-uniform key times is the cubic Hermite spline whose tangent at key i is
(p[i+1] - p[i-1]) / (t[i+1] - t[i-1]), one-sided at the first and last key. It passes through
every key; with two keys it is the straight line.

This module imports only pydantic and numpy: the API validates paths without the compiled core.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterator
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import (
    AfterValidator,
    BaseModel,
    ConfigDict,
    Strict,
    ValidationError,
    ValidationInfo,
    field_validator,
    model_validator,
)
from pydantic_core import PydanticCustomError

from renderer.camera import Camera

DEFAULT_UP = (0.0, 1.0, 0.0)
# A path longer than this (11.5 hours at 24 fps) is a typo, and would make validation slow.
MAX_FRAMES = 1_000_000
# The largest frame number: results are named and addressed by it (frames/0123.exr,
# /v1/jobs/{id}/frames/123.png), and key times x fps must land within it.
MAX_FRAME_NUMBER = 10_000_000
# Relative tolerances for degenerate cameras: target on the eye, `up` along the view direction.
_MIN_VIEW_LENGTH = 1e-9
_MIN_UP_SINE = 1e-6
_UNIT_QUATERNION_TOLERANCE = 1e-3
# The type of the error that carries several (relative path, message) problems of one object.
_PROBLEMS = "camera_path_problems"

Problem = tuple[str, str]  # (JSON path, message)


class CameraPathError(ValueError):
    """An invalid camera path. `errors` lists every problem as (JSON path, message)."""

    def __init__(self, errors: list[Problem]):
        self.errors = errors
        lines = "\n".join(f"{path}: {message}" for path, message in errors)
        super().__init__(f"invalid camera path:\n{lines}")


# --- field types --------------------------------------------------------------------------------


def _check(predicate, message: str):
    def check(value):
        if not predicate(value):
            raise PydanticCustomError("value_error", message)
        return value

    return AfterValidator(check)


# Ints are accepted as floats; bools and numeric strings are not. NaN and infinities are refused
# by the models' `allow_inf_nan=False`.
Finite = Annotated[float, Strict()]
Positive = Annotated[float, Strict(), _check(lambda v: v > 0, "must be > 0")]
FovY = Annotated[float, Strict(), _check(lambda v: 0 < v < 180, "must be in (0, 180)")]
FrameNumber = Annotated[
    int, Strict(), _check(lambda v: 0 <= v <= MAX_FRAME_NUMBER, f"must be in [0, {MAX_FRAME_NUMBER}]")
]
Vec3 = tuple[Finite, Finite, Finite]
Quaternion = tuple[Finite, Finite, Finite, Finite]  # [x, y, z, w]


class _Schema(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, frozen=True)


def _raise_problems(problems: list[Problem]) -> None:
    """Raise several problems of one object as one pydantic error that keeps each relative path."""
    if problems:
        summary = "; ".join(f"{path}: {message}" for path, message in problems)
        raise PydanticCustomError(
            _PROBLEMS, "{summary}", {"summary": summary, "problems": problems}
        )


def _look_at_problem(position, target, up) -> Problem | None:
    """Why look_at(position, target, up) has no orientation, as (field, message), or None.

    In plain floats, not numpy: paths of tens of thousands of keys check each key (numpy's
    per-call cost on 3-vectors made a 40,000-key path take 3 s, on the API's event loop). The
    squares' sums overflow to inf as numpy's norms do, so the verdicts are the same."""
    px, py, pz = position
    tx, ty, tz = target
    vx, vy, vz = tx - px, ty - py, tz - pz
    view_length = math.sqrt(vx * vx + vy * vy + vz * vz)
    scale = max(1.0, abs(px), abs(py), abs(pz), abs(tx), abs(ty), abs(tz))
    if not math.isfinite(view_length):  # finite ends 1e308 apart: the direction would be NaN
        return "look_at", "is too far from position: their distance overflows"
    if view_length <= _MIN_VIEW_LENGTH * scale:
        return "look_at", "must differ from position"
    ux, uy, uz = up
    up_length = math.sqrt(ux * ux + uy * uy + uz * uz)
    if up_length == 0:
        return "up", "must not be zero"
    if not math.isfinite(up_length):
        return "up", "is too long: its length overflows"
    ax, ay, az = vx / view_length, vy / view_length, vz / view_length
    bx, by, bz = ux / up_length, uy / up_length, uz / up_length
    cx, cy, cz = ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx
    sine = math.sqrt(cx * cx + cy * cy + cz * cz)
    if not sine >= _MIN_UP_SINE:  # (NaN too)
        return "up", "must not be parallel to the view direction (look_at - position)"
    return None


# --- the schema ---------------------------------------------------------------------------------


class CameraPose(_Schema):
    """One camera: `look_at` (+ `up`, default +Y) or `rotation`, plus the lens."""

    position: Vec3
    look_at: Vec3 | None = None
    up: Vec3 | None = None
    rotation: Quaternion | None = None  # unit quaternion [x, y, z, w], world-from-camera
    fov_y: FovY = 50.0
    near: Positive = 0.1
    far: Positive = 1000.0

    @field_validator("far")
    @classmethod
    def _far_beyond_near(cls, far: float, info: ValidationInfo) -> float:
        # A field check (not a model check) so it is reported alongside other fields' errors.
        near = info.data.get("near")
        if near is not None and far <= near:
            raise PydanticCustomError("value_error", f"must be greater than near ({near:g})")
        return far

    @model_validator(mode="after")
    def _valid_pose(self) -> CameraPose:
        _raise_problems(list(self._problems()))
        return self

    def _problems(self) -> Iterator[Problem]:
        if self.rotation is not None:
            if self.look_at is not None or self.up is not None:
                yield "rotation", "give either rotation or look_at (and up), not both"
            norm = math.sqrt(sum(c * c for c in self.rotation))
            if abs(norm - 1.0) > _UNIT_QUATERNION_TOLERANCE:
                yield "rotation", f"must be a unit quaternion [x, y, z, w] (its norm is {norm:.6g})"
        elif self.look_at is None:
            yield "look_at", "give look_at (and up) or rotation"
        else:
            problem = _look_at_problem(self.position, self.look_at, self.up_or_default)
            if problem is not None:
                yield problem

    @property
    def up_or_default(self) -> tuple[float, float, float]:
        return self.up if self.up is not None else DEFAULT_UP

    @property
    def orientation_kind(self) -> str:
        return "rotation" if self.rotation is not None else "look_at"


class Key(CameraPose):
    """A keyframe: a camera at a time in seconds."""

    time: Finite


class CameraPath(_Schema):
    """A validated camera path (schema version 1)."""

    version: Literal[1]
    fps: Positive = 24.0
    frames: tuple[FrameNumber, FrameNumber] | None = None  # [first, last], inclusive
    interpolation: Literal["linear", "catmull-rom"] = "linear"
    keys: list[Key] | None = None
    cameras: list[CameraPose] | None = None
    scene_camera: Annotated[str, _check(lambda v: v.strip() != "", "must not be empty")] | None = (
        None
    )

    @model_validator(mode="after")
    def _valid_path(self) -> CameraPath:
        problems = list(self._problems())
        if not problems and self.keys is not None:
            problems = list(self._interpolation_problems())
        _raise_problems(problems)
        return self

    def _problems(self) -> Iterator[Problem]:
        given = [
            name for name in ("keys", "cameras", "scene_camera") if getattr(self, name) is not None
        ]
        if not given:
            yield "keys", "give keys, cameras or scene_camera"
        for name in given[1:]:
            yield name, f"give only one of keys, cameras and scene_camera ({given[0]} is given)"
        if self.frames is not None:
            first, last = self.frames
            if last < first:
                yield "frames[1]", f"must be >= frames[0] ({first})"
            elif last - first + 1 > MAX_FRAMES:
                yield "frames", f"at most {MAX_FRAMES} frames"
        if self.keys is not None:
            yield from self._key_problems()
        if self.cameras is not None:
            if not self.cameras:
                yield "cameras", "must hold at least one camera"
            elif self.frames is not None and self.frames[1] >= self.frames[0]:
                count = self.frames[1] - self.frames[0] + 1
                if len(self.cameras) != count:
                    yield (
                        "cameras",
                        (
                            f"holds {len(self.cameras)} cameras but frames "
                            f"[{self.frames[0]}, {self.frames[1]}] has {count}"
                        ),
                    )
            elif self.frames is None and len(self.cameras) > MAX_FRAMES:
                yield "cameras", f"at most {MAX_FRAMES} cameras"

    def _key_problems(self) -> Iterator[Problem]:
        keys = self.keys
        if not keys:
            yield "keys", "must hold at least one key"
            return
        for i in range(1, len(keys)):
            if keys[i].time <= keys[i - 1].time:
                yield (
                    f"keys[{i}].time",
                    f"must be greater than keys[{i - 1}].time ({keys[i - 1].time:g})",
                )
        kind = keys[0].orientation_kind
        for i, key in enumerate(keys[1:], start=1):
            if key.orientation_kind != kind:
                yield (
                    f"keys[{i}].{key.orientation_kind}",
                    f"all keys must orient the camera the same way (keys[0] gives {kind})",
                )
        if self.frames is None:
            # (Checked first: 1e308 s at 24 fps is no frame number, and ceil(-inf) or floor(inf)
            # raises. Keys before time 0 are fine: frames start at 0.)
            first_at, last_at = keys[0].time * self.fps, keys[-1].time * self.fps
            if not (math.isfinite(first_at) and last_at <= MAX_FRAME_NUMBER):
                yield "frames", (f"the key times x fps reach outside frames 0 to {MAX_FRAME_NUMBER}: "
                                 "give frames [first, last]")
                return
            first, last = _frames_covered(keys[0].time, keys[-1].time, self.fps)
            if last < first:
                yield "frames", "the key times cover no frame: give frames [first, last]"
            elif last - first + 1 > MAX_FRAMES:
                yield "frames", f"the key times cover more than {MAX_FRAMES} frames: give frames"

    def _interpolation_problems(self) -> Iterator[Problem]:
        """Interpolated look-at cameras can degenerate between valid keys: find the first frame."""
        if self.keys[0].orientation_kind != "look_at" or len(self.keys) == 1:
            return
        frames = np.arange(self.frame_range().start, self.frame_range().stop)
        columns = _key_columns(self)
        for chunk in np.array_split(frames, max(1, len(frames) // 65536)):
            if len(chunk) == 0:
                continue
            sample = _sample_keys(self, chunk / self.fps, columns)
            bad = _degenerate(sample["position"], sample["look_at"], sample["up"])
            if bad.any():
                i = int(np.argmax(bad))
                frame = int(chunk[i])
                field, message = _look_at_problem(
                    sample["position"][i], sample["look_at"][i], sample["up"][i]
                ) or ("look_at", "is degenerate")
                yield (
                    "keys",
                    (
                        f"frame {frame} (time {frame / self.fps:g} s): the interpolated "
                        f"camera's {field} {message}"
                    ),
                )
                return

    def frame_range(self) -> range:
        """The frames to render: `frames` if given, else those the keys or cameras cover."""
        if self.frames is not None:
            return range(self.frames[0], self.frames[1] + 1)
        if self.keys is not None:
            first, last = _frames_covered(self.keys[0].time, self.keys[-1].time, self.fps)
            return range(first, last + 1)
        if self.cameras is not None:
            return range(len(self.cameras))
        raise ValueError(f"the frames of scene camera {self.scene_camera!r} come from the scene")


def with_given_timing(scene_path: Any, given: CameraPath) -> Any:
    """A scene camera's path with the `fps` its naming path gives: `frames` and `fps` only
    default to the scene's animation (DESIGN.md). (`frames` needs nothing here: the naming
    path's frame_range gives them.)"""
    if isinstance(scene_path, CameraPath) and "fps" in given.model_fields_set:
        return scene_path.model_copy(update={"fps": given.fps})
    return scene_path


def _frames_covered(t0: float, t1: float, fps: float) -> tuple[int, int]:
    # A hair of slack so a key at exactly frame / fps covers that frame despite rounding.
    return max(0, math.ceil(t0 * fps - 1e-9)), math.floor(t1 * fps + 1e-9)


# --- parsing ------------------------------------------------------------------------------------


def _json_path(loc: tuple) -> str:
    path = ""
    for part in loc:
        path += f"[{part}]" if isinstance(part, int) else (f".{part}" if path else str(part))
    return path


def _join(base: str, relative: str) -> str:
    if not base:
        return relative
    return base + relative if relative.startswith("[") else f"{base}.{relative}"


def _errors_of(exc: ValidationError) -> list[Problem]:
    errors: list[Problem] = []
    for error in exc.errors():
        base = _json_path(error["loc"])
        if error["type"] == _PROBLEMS:
            errors.extend((_join(base, rel), msg) for rel, msg in error["ctx"]["problems"])
        else:
            errors.append((base or "$", error["msg"]))
    return errors


def parse_camera_path(data: dict | str | bytes) -> CameraPath:
    """Validate a camera path, as JSON text or as the decoded object. Raises CameraPathError."""
    if isinstance(data, (str, bytes, bytearray)):
        try:
            data = json.loads(data)
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise CameraPathError([("$", f"not valid JSON: {exc}")]) from None
        except RecursionError:
            raise CameraPathError([("$", "not valid JSON: nested too deeply")]) from None
    try:
        return CameraPath.model_validate(data)
    except ValidationError as exc:
        raise CameraPathError(_errors_of(exc)) from None


# --- evaluation ---------------------------------------------------------------------------------


def _segments(times: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For clamped times t: the segment index i (keys i, i + 1) and the fraction u in [0, 1]."""
    t = np.clip(t, times[0], times[-1])
    i = np.clip(np.searchsorted(times, t, side="right") - 1, 0, len(times) - 2)
    u = (t - times[i]) / (times[i + 1] - times[i])
    return i, u


def _catmull_rom_tangents(times: np.ndarray, points: np.ndarray) -> np.ndarray:
    tangents = np.empty_like(points)
    tangents[1:-1] = (points[2:] - points[:-2]) / (times[2:] - times[:-2])[:, None]
    tangents[0] = (points[1] - points[0]) / (times[1] - times[0])
    tangents[-1] = (points[-1] - points[-2]) / (times[-1] - times[-2])
    return tangents


def _interpolate_points(times, points, i, u, catmull_rom: bool) -> np.ndarray:
    p0, p1 = points[i], points[i + 1]
    u = u[:, None]
    if not catmull_rom:
        return p0 + u * (p1 - p0)
    m = _catmull_rom_tangents(times, points)
    dt = (times[i + 1] - times[i])[:, None]
    u2, u3 = u * u, u * u * u
    return (
        (2 * u3 - 3 * u2 + 1) * p0
        + (u3 - 2 * u2 + u) * dt * m[i]
        + (-2 * u3 + 3 * u2) * p1
        + (u3 - u2) * dt * m[i + 1]
    )


def _slerp(q0: np.ndarray, q1: np.ndarray, u: np.ndarray) -> np.ndarray:
    q0 = q0 / np.linalg.norm(q0, axis=1, keepdims=True)
    q1 = q1 / np.linalg.norm(q1, axis=1, keepdims=True)
    dot = np.sum(q0 * q1, axis=1)
    q1 = np.where((dot < 0)[:, None], -q1, q1)  # the shorter way round
    dot = np.abs(dot)
    theta = np.arccos(np.clip(dot, -1.0, 1.0))
    sin_theta = np.sin(theta)
    near = sin_theta < 1e-6  # nearly equal: lerp is exact enough and avoids 0 / 0
    safe = np.where(near, 1.0, sin_theta)
    w0 = np.where(near, 1 - u, np.sin((1 - u) * theta) / safe)
    w1 = np.where(near, u, np.sin(u * theta) / safe)
    q = w0[:, None] * q0 + w1[:, None] * q1
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def _key_columns(path: CameraPath) -> dict[str, np.ndarray]:
    """The keys' values as arrays: made once by callers that sample a path many times (a
    40,000-key path's check rebuilt them for every chunk of frames)."""
    keys = path.keys or []
    column = lambda get: np.array([get(k) for k in keys], dtype=np.float64)
    columns = {"time": column(lambda k: k.time), "position": column(lambda k: k.position),
               "fov_y": column(lambda k: k.fov_y), "near": column(lambda k: k.near),
               "far": column(lambda k: k.far)}
    if keys and keys[0].orientation_kind == "rotation":
        columns["rotation"] = column(lambda k: k.rotation)
    elif keys:
        columns["look_at"] = column(lambda k: k.look_at)
        columns["up"] = column(lambda k: k.up_or_default)
    return columns


def _sample_keys(path: CameraPath, t: np.ndarray, columns: dict[str, np.ndarray] | None = None) -> dict[str, np.ndarray]:
    """Interpolated key values at times t (seconds), one row per time (`columns`: _key_columns)."""
    keys = path.keys
    t = np.atleast_1d(np.asarray(t, dtype=np.float64))
    columns = columns if columns is not None else _key_columns(path)
    if len(keys) == 1:
        i, u = np.zeros(len(t), dtype=np.int64), np.zeros(len(t))
        times = np.array([keys[0].time, keys[0].time + 1.0])
        pad = lambda a: np.concatenate([a, a[-1:]])
    else:
        times = columns["time"]
        i, u = _segments(times, t)
        pad = lambda a: a
    catmull_rom = path.interpolation == "catmull-rom" and len(keys) > 2
    lerp = lambda a: a[i] + u * (a[i + 1] - a[i])
    sample = {
        "position": _interpolate_points(
            times, pad(columns["position"]), i, u, catmull_rom
        ),
        "fov_y": lerp(pad(columns["fov_y"])),
        "near": lerp(pad(columns["near"])),
        "far": lerp(pad(columns["far"])),
    }
    if keys[0].orientation_kind == "rotation":
        quats = pad(columns["rotation"])
        sample["rotation"] = _slerp(quats[i], quats[i + 1], u)
    else:
        sample["look_at"] = _interpolate_points(
            times, pad(columns["look_at"]), i, u, catmull_rom
        )
        ups = pad(columns["up"])
        sample["up"] = ups[i] + u[:, None] * (ups[i + 1] - ups[i])
    return sample


def _degenerate(position: np.ndarray, target: np.ndarray, up: np.ndarray) -> np.ndarray:
    view = target - position
    scale = np.maximum(1.0, np.maximum(np.abs(position).max(axis=1), np.abs(target).max(axis=1)))
    view_length = np.linalg.norm(view, axis=1)
    up_length = np.linalg.norm(up, axis=1)
    ok = (view_length > _MIN_VIEW_LENGTH * scale) & (up_length > 0)
    with np.errstate(divide="ignore", invalid="ignore"):
        sine = np.linalg.norm(np.cross(view, up), axis=1) / (view_length * up_length)
    return ~(ok & (sine >= _MIN_UP_SINE))


def quaternion_to_matrix(q) -> np.ndarray:
    """The 3x3 rotation of a unit quaternion [x, y, z, w] (normalized first)."""
    x, y, z, w = np.asarray(q, dtype=np.float64) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def _camera(position, fov_y, near, far, width, height, *, rotation=None, look_at=None, up=None):
    if rotation is not None:
        matrix = quaternion_to_matrix(rotation)
        return Camera(
            tuple(float(c) for c in position),
            tuple(map(tuple, matrix.tolist())),
            float(fov_y),
            float(near),
            float(far),
            int(width),
            int(height),
        )
    return Camera.look_at(
        tuple(float(c) for c in position),
        tuple(float(c) for c in look_at),
        tuple(float(c) for c in up),
        fov_y=float(fov_y),
        near=float(near),
        far=float(far),
        width=width,
        height=height,
    )


def _pose_camera(pose: CameraPose, width: int, height: int) -> Camera:
    return _camera(
        pose.position,
        pose.fov_y,
        pose.near,
        pose.far,
        width,
        height,
        rotation=pose.rotation,
        look_at=pose.look_at,
        up=pose.up_or_default,
    )


def camera_at(path: CameraPath, frame: int, width: int, height: int) -> Camera:
    """The camera of `frame` (at time frame / fps) at a full-frame resolution of width x height."""
    if width <= 0 or height <= 0:
        raise ValueError(f"resolution must be positive, got {width}x{height}")
    if path.cameras is not None:
        first = path.frames[0] if path.frames is not None else 0
        index = min(max(frame - first, 0), len(path.cameras) - 1)
        return _pose_camera(path.cameras[index], width, height)
    if path.keys is None:
        raise ValueError(f"scene camera {path.scene_camera!r} must be resolved against the scene")
    s = {
        name: values[0] for name, values in _sample_keys(path, np.array([frame / path.fps])).items()
    }
    if "rotation" in s:
        return _camera(
            s["position"], s["fov_y"], s["near"], s["far"], width, height, rotation=s["rotation"]
        )
    problem = _look_at_problem(s["position"], s["look_at"], s["up"])
    if problem is not None:
        raise ValueError(
            f"frame {frame} (time {frame / path.fps:g} s): the interpolated camera's "
            f"{problem[0]} {problem[1]}"
        )
    return _camera(
        s["position"],
        s["fov_y"],
        s["near"],
        s["far"],
        width,
        height,
        look_at=s["look_at"],
        up=s["up"],
    )


def orbit_path(
    bounds,
    frames: int = 48,
    fps: float = 24.0,
    *,
    fov_y: float = 50.0,
    elevation_degrees: float = 25.0,
) -> CameraPath:
    """One turn around a scene's bounds ([[min xyz], [max xyz]]), framing its bounding sphere.

    The orbit is one explicit camera per frame (exact circle, loops seamlessly). The sphere fits
    the vertical field of view, so it fits any frame at least as wide as it is tall.
    """
    if frames < 1:
        raise ValueError(f"an orbit needs at least one frame, got {frames}")
    lo, hi = np.asarray(bounds, dtype=np.float64).reshape(2, 3)
    if not (np.isfinite(lo).all() and np.isfinite(hi).all()):
        raise ValueError(f"scene bounds must be finite, got {lo.tolist()}, {hi.tolist()}")
    center = (lo + hi) / 2
    radius = float(np.linalg.norm(hi - lo)) / 2 or 1.0  # empty or point-like scene: a unit sphere
    distance = 1.1 * radius / math.sin(math.radians(fov_y) / 2)
    near, far = (distance - radius) / 2, 2 * (distance + radius)
    elevation = math.radians(elevation_degrees)
    cameras = []
    for i in range(frames):
        azimuth = 2 * math.pi * i / frames
        offset = distance * np.array(
            [
                math.cos(elevation) * math.sin(azimuth),
                math.sin(elevation),
                math.cos(elevation) * math.cos(azimuth),
            ]
        )
        cameras.append(
            CameraPose(
                position=tuple((center + offset).tolist()),
                look_at=tuple(center.tolist()),
                up=DEFAULT_UP,
                fov_y=fov_y,
                near=near,
                far=far,
            )
        )
    return CameraPath(version=1, fps=fps, frames=(0, frames - 1), cameras=cameras)


# --- which camera a render uses ------------------------------------------------------------------


class UnknownSceneCamera(ValueError):
    """A camera path names a scene camera the scene does not have."""


def no_such_camera(name: str, cameras, warnings=()) -> str:
    """Why a scene camera named `name` cannot be used: the names there are, and what ingest said
    of a camera of that name (an orthographic one is skipped)."""
    known = ", ".join(map(repr, cameras)) or "none"
    said = [w for w in warnings if w.startswith(f"camera {name!r}")]
    return (f"the scene has no camera {name!r} (its cameras: {known})"
            + (f"; when the scene was read: {said[0]}" if said else ""))


def choose_camera(given: CameraPath | None, scene) -> tuple[CameraPath | Camera, str]:
    """The camera path `hiviz render` and the farm's workers render, and where it comes from: a
    given path; the scene camera it names, whose frames and fps it may override (DESIGN.md); else
    the scene's first camera; else one orbit around the scene's bounds. A scene camera without
    animation is a fixed `Camera`. Raises UnknownSceneCamera, or CameraPathError for a scene
    camera that is not a valid path."""
    if given is not None and given.scene_camera is None:
        return given, "the given camera path"
    if given is not None:
        name = given.scene_camera
        if name not in scene.cameras:
            raise UnknownSceneCamera(no_such_camera(name, scene.cameras, getattr(scene, "warnings", ())))
        return with_given_timing(_scene_camera(scene, name), given), f"scene camera {name!r}"
    if scene.cameras:
        name = next(iter(scene.cameras))
        return _scene_camera(scene, name), f"scene camera {name!r}"
    return orbit_path(scene.bounds()), "an orbit around the scene's bounds"


def _scene_camera(scene, name: str) -> CameraPath | Camera:
    value = scene.cameras[name]
    if isinstance(value, (CameraPath, Camera)):
        return value
    try:
        return parse_camera_path(value)
    except CameraPathError as exc:
        raise CameraPathError([(f"scene camera {name!r}: {where}", why) for where, why in exc.errors]) from None


def camera_of(path: CameraPath | Camera, frame: int, width: int, height: int) -> Camera:
    """Frame `frame`'s camera of a chosen path (a fixed `Camera` is the same every frame)."""
    if isinstance(path, Camera):
        return path.with_size(width, height)
    return camera_at(path, frame, width, height)


def frames_of(path: CameraPath | Camera) -> range:
    """A chosen path's frames (a fixed `Camera`: frame 0 alone)."""
    return range(1) if isinstance(path, Camera) else path.frame_range()
