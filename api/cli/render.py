"""`hiviz render`: render a camera path with the farm's planner and assembler.

Without a farm (no --farm, no HIVIZ_REDIS_URL) the tasks (one window over a chunk of frames,
temporal coherence carried inside) run on a local process pool (`worker.local`); with one, the
job is submitted and followed, then downloaded. Either way OUT/ gets the farm's layout, so a
local result equals the farm's bit for bit.
"""

from __future__ import annotations

import os
import re
import time
from enum import StrEnum
from pathlib import Path
from typing import Annotated

import typer
from redis.exceptions import RedisError
from rich.console import Console

from api.cli.scene_files import ROOT_OPTION, root_hint
from renderer.camera import Camera
from renderer.camera_path import (
    MAX_FRAMES,
    CameraPath,
    CameraPathError,
    UnknownSceneCamera,
    choose_camera,
    frames_of,
    parse_camera_path,
)
from renderer.scenes import is_procedural, load_scene_spec
from worker.settings import without_password

SAMPLES = (1, 4, 16, 64)
console = Console(stderr=True, soft_wrap=True)  # messages name paths: never broken mid-line


class Algorithm(StrEnum):
    hzb = "hzb"
    zbuffer = "zbuffer"
    tiling = "tiling"


def parse_size(text: str) -> tuple[int, int]:
    match = re.fullmatch(r"\s*([0-9]+)\s*[xX]\s*([0-9]+)\s*", text)
    if not match or int(match[1]) == 0 or int(match[2]) == 0:
        raise typer.BadParameter(
            f"expected WIDTHxHEIGHT with positive integers, e.g. 512x512, got {text!r}",
            param_hint="--size",
        )
    return int(match[1]), int(match[2])


def parse_frames(text: str) -> range:
    match = re.fullmatch(r"\s*([0-9]+)\s*(?:-\s*([0-9]+)\s*)?", text)
    if not match:
        raise typer.BadParameter(
            f"expected FIRST-LAST or one frame number, e.g. 0-47, got {text!r}",
            param_hint="--frames",
        )
    first = int(match[1])
    last = int(match[2]) if match[2] is not None else first
    if last < first:
        raise typer.BadParameter(
            f"last frame {last} comes before first frame {first}", param_hint="--frames"
        )
    if last - first + 1 > MAX_FRAMES:
        raise typer.BadParameter(f"at most {MAX_FRAMES:,} frames, as in a camera path; got "
                                 f"{last - first + 1:,}", param_hint="--frames")
    return range(first, last + 1)


def read_camera_file(camera_file: Path) -> CameraPath:
    try:
        return parse_camera_path(camera_file.read_bytes())
    except OSError as exc:
        raise typer.BadParameter(
            f"cannot read {camera_file}: {exc.strerror}", param_hint="--camera"
        ) from None
    except CameraPathError as exc:
        raise typer.BadParameter(f"{camera_file}: {exc}", param_hint="--camera") from None


def resolve_camera_path(given: CameraPath | None, scene) -> tuple[CameraPath | Camera, str]:
    """The camera to render and its source, chosen as the farm's workers choose it."""
    try:
        path, source = choose_camera(given, scene)
    except UnknownSceneCamera as exc:
        raise typer.BadParameter(str(exc), param_hint="--camera") from None
    except CameraPathError as exc:
        raise typer.BadParameter(str(exc), param_hint="SCENE") from None
    return path, "--camera" if source == "the given camera path" else source


def _load_scene(spec: str, root: Path | None, local: bool):
    """The scene, read once: rendered here, a built-in scene comes from the host's pack cache
    (with its octrees and tiling structures), as the farm's workers read it."""
    try:
        if local and is_procedural(spec):
            from worker.scenes import builtin_pack
            from worker.settings import get_settings

            return load_scene_spec(str(builtin_pack(spec.strip(), get_settings().cache_dir)))
        return load_scene_spec(spec, root=root)
    except (ValueError, OSError, KeyError) as exc:
        raise typer.BadParameter(str(exc) + root_hint(exc), param_hint="SCENE") from None


def render(
    scene: Annotated[
        str, typer.Argument(metavar="SCENE", help="office:N, office-flat:N, tower:N, a scene file (.glb, .gltf, .usd*, .zip), a .pack or a .npz of arrays")
    ],
    out: Annotated[Path, typer.Option("--out", "-o", help="output folder", file_okay=False)],
    camera: Annotated[
        Path | None,
        typer.Option(
            "--camera",
            help="camera path JSON (schema version 1); default: the scene's first camera, "
            "else an orbit",
            exists=False,
            dir_okay=False,
        ),
    ] = None,
    frames: Annotated[
        str | None,
        typer.Option(help="FIRST-LAST (inclusive) or one frame; default: the camera path's frames"),
    ] = None,
    size: Annotated[str, typer.Option(help="WIDTHxHEIGHT of the full frame")] = "512x512",
    algorithm: Annotated[Algorithm, typer.Option(case_sensitive=False)] = Algorithm.hzb,
    samples: Annotated[int, typer.Option(help="samples per pixel: 1, 4, 16 or 64")] = 1,
    window: Annotated[str, typer.Option(help="window side in pixels (at least 32), or auto")] = "64",
    temporal: Annotated[
        bool,
        typer.Option(
            "--temporal/--no-temporal", help="carry each window's visible set to its next frame"
        ),
    ] = True,
    threads: Annotated[
        int, typer.Option(help="local render processes (tasks in parallel)")
    ] = os.cpu_count() or 1,
    filter: Annotated[str, typer.Option(help="tiling filter: box or cosine")] = "box",
    chunk: Annotated[int, typer.Option(help="frames per task (temporal coherence inside)")] = 8,
    farm: Annotated[
        str | None,
        typer.Option(help="redis://HOST:PORT of a farm to submit to (default $HIVIZ_REDIS_URL)"),
    ] = None,
    root: Annotated[Path | None, ROOT_OPTION] = None,
    tenant: Annotated[
        str | None,
        typer.Option(help="with --farm: list the job on the dashboard and API under this tenant "
                          "(its tokens see it, can pause or cancel it)"),
    ] = None,
) -> None:
    """Render frames of a camera path to OUT/ (frames, work, stats, windows.json, report.html)."""
    width, height = parse_size(size)
    if samples not in SAMPLES:
        raise typer.BadParameter(
            f"must be one of {', '.join(map(str, SAMPLES))}, got {samples}", param_hint="--samples"
        )
    if filter == "cosine-hump":  # the API's name for it
        filter = "cosine"
    if filter not in ("box", "cosine"):
        raise typer.BadParameter(f"must be box or cosine (cosine-hump), got {filter}", param_hint="--filter")
    if threads < 1:
        raise typer.BadParameter(f"must be at least 1, got {threads}", param_hint="--threads")
    if window.strip() != "auto" and not re.fullmatch(r"\s*[0-9]+\s*", window):
        raise typer.BadParameter(f"a number of pixels or auto, got {window!r}", param_hint="--window")
    window = "auto" if window.strip() == "auto" else int(window)
    frame_numbers = parse_frames(frames) if frames is not None else None
    given_path = read_camera_file(camera) if camera is not None else None

    redis_url = farm or os.environ.get("HIVIZ_REDIS_URL")
    if root is not None and redis_url:
        raise typer.BadParameter("the farm's workers read a scene file on their own, without it: "
                                 "make a pack with `hiviz ingest SCENE --root DIR -o scene.pack` and "
                                 "render that", param_hint="--root")
    if tenant is not None and not redis_url:
        raise typer.BadParameter("a local render has no dashboard: give --farm too", param_hint="--tenant")
    submit_as = _tenant_submitter(redis_url, tenant) if tenant is not None else None
    started = time.perf_counter()
    loaded = _load_scene(scene, root, local=not redis_url)
    load_seconds = time.perf_counter() - started
    path, source = resolve_camera_path(given_path, loaded)
    if frame_numbers is None and given_path is not None and given_path.frames is not None:
        frame_numbers = given_path.frame_range()  # a scene camera's path may give its own frames
    if frame_numbers is None:
        try:
            frame_numbers = frames_of(path)
        except ValueError as exc:
            raise typer.BadParameter(f"{exc}: give --frames", param_hint="--frames") from None

    spec = _job_spec(scene, given_path, frame_numbers, width, height, algorithm.value, samples,
                     filter, window, chunk, temporal)
    console.print(f"[bold]{scene}[/]: {loaded.triangle_count:,} triangles in "
                  f"{loaded.instance_count:,} instances (loaded in {load_seconds:.2f} s)")
    console.print(f"camera: {source}")
    started = time.perf_counter()
    try:
        if redis_url:
            from worker.client import submit_and_follow

            console.print(f"submitting to the farm at {without_password(redis_url)}")
            if submit_as is None:
                submit_and_follow(spec, redis_url, out, progress=True)
            else:
                submit_as(spec, scene, out)
        else:
            from worker.local import render_local

            render_local(spec, out, progress=True, processes=threads, scene=loaded)  # not read again
    except (ValueError, RuntimeError, OSError) as exc:
        console.print(f"[red]error:[/] {exc}")
        raise typer.Exit(1) from None
    except RedisError as exc:
        console.print(f"[red]error:[/] the farm's Redis at {without_password(redis_url)}: {exc}")
        raise typer.Exit(1) from None
    elapsed = time.perf_counter() - started
    n = len(frame_numbers)
    report = out / "report.html"
    console.print(f"{n} frames in {elapsed:.2f} s ({1000 * elapsed / n:.1f} ms per frame) -> {out}"
                  + (f"; report: {report}" if report.exists() else ""))


def _tenant_submitter(redis_url: str, tenant: str):
    """`submit(spec, scene, out)` queueing jobs as `tenant`'s, as the API's submit does (its task
    limit and the tenant's jobs in flight, api/app/jobs.py), then following them. Refused now,
    before the scene is loaded, if no token acts for the tenant: nobody could open its jobs.
    The no-auth API's one tenant needs none."""
    from api.app.context import Context
    from api.app.errors import ApiError
    from api.app.jobs import submit_spec
    from api.app.records import new_id
    from api.app.settings import LOCAL_TENANT, ApiSettings
    from worker.client import follow_and_download
    from worker.spec import JobSpec

    ctx = Context(ApiSettings(redis_url=redis_url))
    try:
        known = tenant == LOCAL_TENANT or ctx.records.tenant_has_tokens(tenant)
    except RedisError as exc:
        console.print(f"[red]error:[/] the farm's Redis at {without_password(redis_url)}: {exc}")
        raise typer.Exit(1) from None
    if not known:
        raise typer.BadParameter(f"no token acts for tenant {tenant!r} on this farm (make one with "
                                 f"`hiviz token create --tenant {tenant}`)", param_hint="--tenant")

    def submit(spec: JobSpec, scene: str, out: Path) -> None:
        job_id = new_id()
        try:
            submit_spec(ctx, tenant, spec, scene, job_id)
        except ApiError as exc:
            raise ValueError(f"refused for tenant {tenant!r}: {exc.detail}") from None
        console.print(f"job {job_id}: on the dashboard of tenant {tenant!r}, /jobs/{job_id}")
        follow_and_download(ctx.farm, job_id, out, progress=True)

    return submit


def _job_spec(scene: str, camera_path: CameraPath | None, frames: range | None, width: int,
              height: int, algorithm: str, samples: int, filter: str, window: int | str, chunk: int,
              temporal: bool):
    """The farm's job spec for these arguments: local and farm renders share planner and assembler."""
    from pydantic import ValidationError

    from worker.spec import JobSpec

    local = Path(scene)
    if local.suffix and local.exists():
        scene = str(local.resolve())
    try:
        return JobSpec(
            scene=scene,
            camera=camera_path.model_dump(mode="json", exclude_none=True)
            if camera_path is not None else None,
            frames=(frames.start, frames.stop - 1) if frames is not None else None,
            width=width, height=height, algorithm=algorithm, samples=samples,
            filter="cosine-hump" if filter == "cosine" else filter, window=window, chunk=chunk,
            temporal=temporal)
    except ValidationError as exc:
        first = exc.errors()[0]
        where = ".".join(str(p) for p in first["loc"]) or "job"
        where = {"width": "size", "height": "size"}.get(where, where)  # the options' names
        raise typer.BadParameter(first["msg"].removeprefix("Value error, "),
                                 param_hint=f"--{where}") from None


def register(app: typer.Typer) -> None:
    app.command("render")(render)
    if app.registered_callback is None:
        # Typer runs a lone command as the whole program (`hiviz SCENE`, not `hiviz render SCENE`)
        # unless the app has a callback; keep `hiviz render` stable while it is the only command.
        app.callback()(lambda: None)
