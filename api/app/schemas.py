"""Response bodies of the API (request bodies are the farm's own `JobSpec`, see jobs router)."""

from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field

SceneState = Literal["ingesting", "ready", "failed"]
JobState = Literal["queued", "running", "paused", "finished", "failed", "cancelled"]


class Problem(BaseModel):
    """An RFC 9457 problem document (`application/problem+json`)."""

    model_config = ConfigDict(extra="allow")
    type: str = Field(examples=["/problems/not-found"])
    title: str
    status: int
    detail: str
    instance: str


class ValidationProblem(Problem):
    errors: list[dict[str, Any]] = Field(
        default_factory=list, description="every error with its field path, e.g. body.frames")


class SceneSummary(BaseModel):
    model_config = ConfigDict(extra="allow")
    name: str = ""
    triangles: int = Field(ge=0)
    stored_triangles: int = Field(default=0, ge=0)
    prototypes: int = Field(default=0, ge=0)
    instances: int = Field(ge=0)
    materials: int = Field(default=0, ge=0)
    bounds: list[list[float]] = Field(default_factory=list)
    cameras: dict[str, dict[str, Any]] = Field(default_factory=dict)
    warnings: list[str] = Field(default_factory=list)


class SceneOut(BaseModel):
    id: str = Field(description="use it as a job's `scene`", examples=["3f2a9c0e5b7d41c8a6e0f1d2c3b4a596"])
    filename: str
    state: SceneState
    code: str | None = Field(default=None, description="why ingest refused it, machine-readable")
    reason: str | None = Field(default=None, description="why ingest refused it, for people")
    sha256: str = Field(description="the bundle's SHA-256; for a zip with several scene files at its top, whose name picks the scene, of the bundle's SHA-256 and that name")
    bytes: int = Field(ge=0)
    created_at: float
    summary: SceneSummary | None = None


class SceneList(BaseModel):
    scenes: list[SceneOut]


class FrameProgress(BaseModel):
    frame: int
    windows_done: int = Field(ge=0)
    windows_total: int = Field(ge=0)
    assembled: bool


class Progress(BaseModel):
    windows_done: int = Field(ge=0)
    windows_total: int = Field(ge=0)
    fraction: float = Field(ge=0, le=1)
    frames_assembled: int = Field(ge=0)
    frames_total: int = Field(ge=0)
    frames: list[FrameProgress] = Field(default_factory=list)


class JobOut(BaseModel):
    id: str
    state: JobState
    reason: str = ""
    scene: str = Field(description="the scene as submitted: a scene id or a built-in scene")
    spec: dict[str, Any]
    created_at: float
    started_at: float | None = None
    finished_at: float | None = None
    window_size: int
    windows_per_frame: int
    tasks: int
    progress: Progress
    window_ms_mean: float | None = Field(
        default=None, description="mean measured render time of the windows done so far")
    eta_seconds: float | None = Field(
        default=None, description="seconds left at the pace measured so far, while queued or running")
    links: dict[str, str] = Field(default_factory=dict)


class JobSummary(BaseModel):
    id: str
    state: JobState
    reason: str = ""
    scene: str
    created_at: float
    frames: int
    fraction: float = Field(ge=0, le=1, description="windows stored of all windows: the job's own progress.fraction")
    scene_file: str = Field(default="", description="an uploaded scene's file name (`scene` is its id)")


class JobList(BaseModel):
    jobs: list[JobSummary]
    total: int = Field(ge=0, description="jobs matching the filter, before limit and offset")


class ControlOut(BaseModel):
    id: str
    state: JobState
    changed: bool = Field(description="whether this request changed the job")
    tasks_enqueued: int = Field(default=0, ge=0)


class WorkerOut(BaseModel):
    name: str
    host: str = ""
    pid: int | None = None
    busy: bool
    job: str | None = Field(default=None, description="shown only for the caller's own jobs")
    task: str | None = None
    task_since: float | None = None
    last_heartbeat: float
    heartbeat_age_s: float
    silent: bool = Field(default=False, description=(
        "no heartbeat for over three intervals: likely gone (killed, its host lost); its task "
        "goes back to the queue when its lease runs out"))
    started_at: float | None = None
    load: float | None = Field(
        default=None, description="share of its life the worker spent running tasks (0-1)")
    tasks_done: int | None = None
    tasks_failed: int | None = None


class WorkerList(BaseModel):
    workers: list[WorkerOut]


class Health(BaseModel):
    status: Literal["ok", "unavailable"]
    checks: dict[str, str] = Field(default_factory=dict)
