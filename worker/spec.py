"""The job spec: what a user asks the farm (or `hiviz render`) to do. Shared with the API.

Validation here is complete enough that a spec which passes never fails later for a reason the
user could have been told at submit time (window too small, frames reversed, size 0, ...).
Importing this module needs neither Redis nor the compiled core.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationInfo, field_validator, model_validator

from renderer.camera_path import MAX_FRAME_NUMBER

MIN_WINDOW = 32
MAX_SIDE = 16384  # pixels: the largest image side, and so the largest window
WINDOW_TOO_SMALL = (
    "window size {size} is under 32 pixels: the seed's parallel study (section 4.5, Figure 10) "
    "found rendering in windows cheap only for 32x32 windows and larger; below that the time per "
    "window stops shrinking with its area"
)

Algorithm = Literal["zbuffer", "hzb", "tiling"]
Output = Literal["exr", "png", "work", "stats"]
Priority = Literal["high", "normal", "low"]
ALL_OUTPUTS: tuple[Output, ...] = ("exr", "png", "work", "stats")


class JobSpec(BaseModel):
    """One animation job: a scene, a camera path, frames, image size and how to render them."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    scene: str = Field(
        min_length=1,
        description="a built-in scene (`office:6`), or a scene pack: a path or URL, or "
        "`scenes/<id>.hvpack` relative to the farm's storage",
        examples=["office:6"])
    camera: dict[str, Any] | None = Field(
        default=None,
        description="a camera path (JSON schema version 1, see DESIGN.md); none: the scene's first camera, else an orbit around it")
    frames: tuple[int, int] | None = Field(
        default=None, description="first and last frame, inclusive; none: the camera path's range",
        examples=[[0, 47]])
    width: Annotated[int, Field(ge=1, le=MAX_SIDE)] = 512
    height: Annotated[int, Field(ge=1, le=MAX_SIDE)] = 512
    algorithm: Algorithm = "hzb"
    samples: Literal[1, 4, 16, 64] = 1
    filter: Literal["box", "cosine-hump"] = "box"
    window: int | Literal["auto"] = Field(
        default="auto", description="window side in pixels (at least 32), or `auto`")
    chunk: Annotated[int, Field(ge=1, le=100_000)] = Field(
        default=8, description="consecutive frames per task (temporal coherence is carried inside)")
    temporal: bool = True
    outputs: tuple[Output, ...] = ALL_OUTPUTS
    priority: Priority = "normal"

    @field_validator("window")
    @classmethod
    def _window_at_least_32(cls, value: int | str) -> int | str:
        if isinstance(value, int) and value < MIN_WINDOW:
            raise ValueError(WINDOW_TOO_SMALL.format(size=value))
        if isinstance(value, int) and value > MAX_SIDE:
            raise ValueError(f"window size is at most {MAX_SIDE} pixels, the largest image side")
        return value

    @field_validator("filter", mode="before")
    @classmethod
    def _filter_alias(cls, value: Any) -> Any:
        # `hiviz render --filter cosine` and the issue call it so: one filter, two names.
        return "cosine-hump" if value == "cosine" else value

    @field_validator("filter")
    @classmethod
    def _filter_fits_algorithm(cls, value: str, info: ValidationInfo) -> str:
        # Accepted elsewhere, it filtered nothing yet widened every window by its apron and was
        # recorded in job.json as if it had. A job stored before this rule still runs (load).
        if (info.context or {}).get("stored"):
            return value
        if value == "cosine-hump" and (info.data.get("algorithm"), info.data.get("samples")) != ("tiling", 64):
            raise ValueError("the cosine-hump filter is tiling's at 64 samples; hzb and zbuffer "
                             "box-filter their samples (filter box)")
        return value

    @field_validator("frames")
    @classmethod
    def _frames_in_order(cls, value: tuple[int, int] | None) -> tuple[int, int] | None:
        if value is None:
            return value
        first, last = value
        if first < 0:
            raise ValueError(f"frames start at 0 or later, got {first}")
        if last > MAX_FRAME_NUMBER:
            raise ValueError(f"frame numbers go up to {MAX_FRAME_NUMBER:,}")
        if last < first:
            raise ValueError(f"frames are reversed: last frame {last} comes before first frame {first}")
        return value

    @field_validator("outputs")
    @classmethod
    def _outputs_unique(cls, value: tuple[str, ...]) -> tuple[str, ...]:
        if not value:
            raise ValueError("ask for at least one output")
        return tuple(dict.fromkeys(value))

    @field_validator("camera")
    @classmethod
    def _camera_path_valid(cls, value: dict[str, Any] | None) -> dict[str, Any] | None:
        if value is None:
            return value
        from renderer.camera_path import parse_camera_path

        try:
            parse_camera_path(value)
        except ValueError as exc:  # CameraPathError lists every problem with its JSON path
            raise ValueError(str(exc)) from exc
        return value

    @model_validator(mode="after")
    def _frames_known(self) -> JobSpec:
        # A scene's camera (named, or the first when none is given) brings its frames from the
        # scene (DESIGN.md): whoever holds the scene fills them in (with_scene_frames).
        if self.frames is None and self.camera_frame_range() is None and self.scene_camera_name() is False:
            raise ValueError("give `frames` (first, last): the camera path does not say which frames")
        return self

    @field_validator("samples")
    @classmethod
    def _samples_fit_algorithm(cls, value: int, info: ValidationInfo) -> int:
        if info.data.get("algorithm") == "tiling" and value not in (1, 64):
            raise ValueError(f"tiling renders 1 (point sampled) or 64 (8 x 8 oversampled) samples per "
                             f"pixel, not {value}")
        return value

    @classmethod
    def load(cls, data: str | bytes | dict[str, Any]) -> JobSpec:
        """A spec the farm stored (or handed to its pool): checked as when it was accepted, not
        refused by a rule for new jobs added since (a farm upgraded under running jobs)."""
        context = {"stored": True}
        if isinstance(data, (str, bytes)):
            return cls.model_validate_json(data, context=context)
        return cls.model_validate(data, context=context)

    def scene_camera_name(self) -> str | None | bool:
        """The scene camera the job looks through: its name, None for the scene's first camera,
        or False when the job brings its own camera path."""
        if self.camera is None:
            return None
        name = self.camera.get("scene_camera")
        return name if isinstance(name, str) else False

    def with_scene_frames(self, cameras: dict[str, dict[str, Any]]) -> JobSpec:
        """This spec with `frames` taken from the scene's camera animation when it gives none;
        `cameras` maps names to {"frames": [first, last] or None, ...} (the scene summary's)."""
        if self.frames is not None or self.camera_frame_range() is not None:
            return self
        name = self.scene_camera_name()
        if name is None:
            name = next(iter(cameras), None)
        entry = cameras.get(name) if isinstance(name, str) else None
        frames = entry.get("frames") if entry else None
        if not frames:
            what = f"scene camera {name!r} has no animation" if entry else "the scene has no camera"
            raise ValueError(f"give `frames` (first, last): the {what} to take them from")
        return self.model_validate({**self.to_json(), "frames": [int(frames[0]), int(frames[1])]})

    def camera_frame_range(self) -> tuple[int, int] | None:
        if self.camera is None:
            return None
        from renderer.camera_path import parse_camera_path

        try:
            rng = parse_camera_path(self.camera).frame_range()
        except ValueError:  # a scene camera: its frames come from the scene
            return None
        return (rng.start, rng.stop - 1) if len(rng) else None

    def frame_range(self) -> tuple[int, int]:
        rng = self.frames or self.camera_frame_range()
        if rng is None:  # a scene camera's frames, not yet taken from the scene
            raise ValueError("the job's frames come from the scene's camera: resolve them with "
                             "with_scene_frames first")
        return rng

    def frame_list(self) -> list[int]:
        first, last = self.frame_range()
        return list(range(first, last + 1))

    @property
    def apron(self) -> int:
        """Pixels rendered around each window so a filter reaching past it still sees them."""
        return 1 if self.filter == "cosine-hump" else 0

    def to_json(self) -> dict[str, Any]:
        return self.model_dump(mode="json")
