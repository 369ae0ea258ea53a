"""`hiviz render`: render a camera path locally, windows of each frame in a thread pool, no Redis.

Writes the farm's output layout (renderer.outputs) under -o OUT/. A window render releases the
GIL, so threads render windows in parallel; with --temporal each window hands its visible set to
the same window of the next frame (seed 2.3), which is why frames are rendered in order.
"""

from __future__ import annotations

import os
import re
import threading
import time
from concurrent.futures import Future, ThreadPoolExecutor
from enum import StrEnum
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)

from renderer.camera import Camera
from renderer.camera_path import (
    CameraPath,
    CameraPathError,
    camera_at,
    orbit_path,
    parse_camera_path,
)
from renderer.outputs import FrameImages, Rect, WindowRecord, write_outputs, write_windows_json

SAMPLES = (1, 4, 16, 64)
console = Console(stderr=True)


class Algorithm(StrEnum):
    hzb = "hzb"
    zbuffer = "zbuffer"
    tiling = "tiling"


def parse_size(text: str) -> tuple[int, int]:
    match = re.fullmatch(r"\s*(\d+)\s*[xX]\s*(\d+)\s*", text)
    if not match or int(match[1]) == 0 or int(match[2]) == 0:
        raise typer.BadParameter(
            f"expected WIDTHxHEIGHT with positive integers, e.g. 512x512, got {text!r}",
            param_hint="--size",
        )
    return int(match[1]), int(match[2])


def parse_frames(text: str) -> range:
    match = re.fullmatch(r"\s*(\d+)\s*(?:-\s*(\d+)\s*)?", text)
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
    return range(first, last + 1)


def _as_camera_path(value: Any, name: str) -> CameraPath | Camera:
    if isinstance(value, (CameraPath, Camera)):
        return value
    try:
        return parse_camera_path(value)
    except CameraPathError as exc:
        raise typer.BadParameter(f"scene camera {name!r}: {exc}", param_hint="SCENE") from None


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
    """The camera to render and its source: --camera, the scene's first camera, or an orbit."""
    if given is not None and given.scene_camera is None:
        return given, "--camera"
    if given is not None:
        if given.scene_camera not in scene.cameras:
            known = ", ".join(map(repr, scene.cameras)) or "none"
            raise typer.BadParameter(
                f"the scene has no camera {given.scene_camera!r} (its cameras: {known})",
                param_hint="--camera",
            )
        name = given.scene_camera
        return _as_camera_path(scene.cameras[name], name), f"scene camera {name!r}"
    if scene.cameras:
        name = next(iter(scene.cameras))
        return _as_camera_path(scene.cameras[name], name), f"scene camera {name!r}"
    return orbit_path(scene.bounds()), "an orbit around the scene's bounds"


def _camera_for(path: CameraPath | Camera, frame: int, width: int, height: int) -> Camera:
    if isinstance(path, Camera):
        return path.with_size(width, height)
    return camera_at(path, frame, width, height)


def _frames_of(path: CameraPath | Camera) -> range:
    if isinstance(path, Camera):
        return range(0, 1)
    return path.frame_range()


def _load_scene(spec: str):
    from renderer.scenes import load_scene_spec

    try:
        return load_scene_spec(spec)
    except (ValueError, OSError, KeyError) as exc:
        raise typer.BadParameter(str(exc), param_hint="SCENE") from None


def render(
    scene: Annotated[
        str, typer.Argument(metavar="SCENE", help="office:N, office-flat:N, or a .npz of arrays")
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
    window: Annotated[int, typer.Option(help="window side in pixels")] = 64,
    temporal: Annotated[
        bool,
        typer.Option(
            "--temporal/--no-temporal", help="carry each window's visible set to its next frame"
        ),
    ] = True,
    threads: Annotated[
        int, typer.Option(help="render threads (windows in parallel)")
    ] = os.cpu_count() or 1,
) -> None:
    """Render frames of a camera path to OUT/frames, OUT/work, OUT/stats and OUT/windows.json."""
    width, height = parse_size(size)
    if samples not in SAMPLES:
        raise typer.BadParameter(
            f"must be one of {', '.join(map(str, SAMPLES))}, got {samples}", param_hint="--samples"
        )
    if window < 1:
        raise typer.BadParameter(f"must be at least 1 pixel, got {window}", param_hint="--window")
    if threads < 1:
        raise typer.BadParameter(f"must be at least 1, got {threads}", param_hint="--threads")
    frame_numbers = parse_frames(frames) if frames is not None else None
    given_path = read_camera_file(camera) if camera is not None else None

    started = time.perf_counter()
    loaded = _load_scene(scene)
    load_seconds = time.perf_counter() - started
    path, source = resolve_camera_path(given_path, loaded)
    if frame_numbers is None:
        try:
            frame_numbers = _frames_of(path)
        except ValueError as exc:
            raise typer.BadParameter(f"{exc}: give --frames", param_hint="--frames") from None

    from renderer import (
        render as core_render,
    )  # the compiled core: only once the arguments are good

    try:
        options = core_render.RenderOptions(
            algorithm=algorithm.value, samples=samples, temporal=temporal
        )
    except ValueError as exc:
        raise typer.BadParameter(str(exc), param_hint="--algorithm") from None
    started = time.perf_counter()
    core_scene = loaded.to_core()
    build_seconds = time.perf_counter() - started
    console.print(
        f"[bold]{scene}[/]: {loaded.triangle_count:,} triangles in {loaded.instance_count:,} "
        f"instances (loaded in {load_seconds:.2f} s, octrees built in {build_seconds:.2f} s); "
        f"camera: {source}"
    )
    run = _Run(
        core_render,
        core_scene,
        path,
        options,
        out,
        width,
        height,
        window,
        temporal,
        threads,
        info={
            "scene": scene,
            "algorithm": algorithm.value,
            "samples": samples,
            "window_size": window,
            "temporal": temporal,
            "threads": threads,
        },
    )
    try:
        run.render(frame_numbers)
    except (ValueError, RuntimeError) as exc:
        console.print(f"[red]error:[/] {exc}")
        raise typer.Exit(1) from None
    finally:
        run.write_windows()  # also after a failure or Ctrl-C: the windows rendered so far
    console.print(
        f"{len(frame_numbers)} frames in {run.elapsed:.2f} s "
        f"({1000 * run.elapsed / len(frame_numbers):.1f} ms per frame) -> {out}"
    )


class _Run:
    """One `hiviz render` run: frames in order, the windows of a frame in a thread pool."""

    def __init__(
        self,
        core_render,
        core_scene,
        path,
        options,
        out: Path,
        width: int,
        height: int,
        window: int,
        temporal: bool,
        threads: int,
        info: dict[str, Any],
    ):
        self.core_render, self.core_scene, self.path, self.options = (
            core_render,
            core_scene,
            path,
            options,
        )
        self.out, self.width, self.height = out, width, height
        self.rects = core_render.window_grid(width, height, window)
        self.temporal, self.threads, self.info = temporal, threads, info
        self.visible: dict[int, Any] = {}  # window index -> its previous frame's visible set
        self.records: list[WindowRecord] = []
        self.elapsed = 0.0

    def render(self, frame_numbers: range) -> None:
        self.t0 = time.perf_counter()
        progress = Progress(
            TextColumn("{task.description}"),
            BarColumn(),
            MofNCompleteColumn(),
            TextColumn("windows"),
            TimeElapsedColumn(),
            TimeRemainingColumn(),
            console=console,
            transient=False,
        )
        with (
            progress,
            ThreadPoolExecutor(self.threads, thread_name_prefix="window") as pool,
            ThreadPoolExecutor(1, thread_name_prefix="writer") as writer,
        ):
            task = progress.add_task("rendering", total=len(frame_numbers) * len(self.rects))
            writes: list[Future] = []
            for count, frame in enumerate(frame_numbers, start=1):
                progress.update(task, description=f"frame {frame} ({count}/{len(frame_numbers)})")
                camera = _camera_for(self.path, frame, self.width, self.height)
                futures = [
                    pool.submit(self._window, frame, index, rect, camera)
                    for index, rect in enumerate(self.rects)
                ]
                for future in futures:
                    future.add_done_callback(lambda _: progress.advance(task))
                results = [future.result() for future in futures]
                images = FrameImages.empty(self.width, self.height)
                records = []
                for (result, record), rect in zip(results, self.rects, strict=True):
                    images.paste(rect, result)
                    records.append(record)
                    if self.temporal:
                        self.visible[record.window] = result.visible
                self.records.extend(records)
                writes.append(
                    writer.submit(write_outputs, self.out, frame, images, records, self.info)
                )
                for done in [w for w in writes if w.done()]:
                    done.result()  # a failed write stops the run now, not at the end
            for write in writes:
                write.result()
        self.elapsed = time.perf_counter() - self.t0

    def write_windows(self) -> None:
        write_windows_json(
            self.out, self.records, {**self.info, "width": self.width, "height": self.height}
        )

    def _window(self, frame: int, index: int, rect: Rect, camera):
        previous = self.visible.get(index) if self.temporal else None
        start = time.perf_counter()
        result = self.core_render.render_window(
            self.core_scene, camera, rect, self.options, previous=previous
        )
        end = time.perf_counter()
        record = WindowRecord(
            frame=frame,
            window=index,
            rect=rect,
            start=start - self.t0,
            end=end - self.t0,
            render_ms=1000 * (end - start),
            counters=dict(result.stats),
            worker=threading.current_thread().name,
        )
        return result, record


def register(app: typer.Typer) -> None:
    app.command("render")(render)
    if app.registered_callback is None:
        # Typer runs a lone command as the whole program (`hiviz SCENE`, not `hiviz render SCENE`)
        # unless the app has a callback; keep `hiviz render` stable while it is the only command.
        app.callback()(lambda: None)
