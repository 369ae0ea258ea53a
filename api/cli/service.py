"""`hiviz token create / revoke`, `serve`, `submit`, `status`, `jobs`, `download`, `cancel`.

Clients read HIVIZ_API_URL (default http://127.0.0.1:8000) and HIVIZ_TOKEN; `hiviz token create`
and `revoke` talk to the farm's Redis directly (an operator's commands); create prints the new
token last.
"""

from __future__ import annotations

import json
import re
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from enum import StrEnum
from pathlib import Path
from typing import Annotated

import typer

from api.client import TERMINAL, ApiProblem, HivizClient
from worker.settings import without_password

token_app = typer.Typer(no_args_is_help=True, help="API tokens (stored hashed; shown once)")
BUNDLE_SUFFIXES = (".glb", ".gltf", ".usd", ".usda", ".usdc", ".usdz", ".zip")


class Algorithm(StrEnum):
    hzb = "hzb"
    zbuffer = "zbuffer"
    tiling = "tiling"


def register(app: typer.Typer) -> None:
    app.add_typer(token_app, name="token")
    app.command("serve")(serve)
    app.command("submit")(submit)
    app.command("status")(status)
    app.command("jobs")(jobs)
    app.command("download")(download)
    app.command("cancel")(cancel)


def _fail(message: str, code: int = 1) -> None:
    typer.echo(f"hiviz: {message}", err=True)
    raise typer.Exit(code)


@contextmanager
def _api() -> Iterator[HivizClient]:
    """A client of the API at HIVIZ_API_URL; an API that cannot be reached is one line, not a
    traceback."""
    import httpx

    client = HivizClient()
    try:
        with client:
            yield client
    except httpx.TransportError as exc:
        _fail(f"cannot reach the API at {client.url} ({exc or type(exc).__name__}): is `hiviz serve` "
              "or `hiviz up` running there? (HIVIZ_API_URL)")


def _problem(exc: ApiProblem) -> None:
    errors = exc.problem.get("errors") or []
    lines = [f"  {e.get('path')}: {e.get('message')}" for e in errors]
    _fail("\n".join([str(exc), *lines]), 2 if exc.status in (400, 404, 409, 422) else 1)


RedisUrlOption = Annotated[str | None, typer.Option(
    "--redis-url", help="the farm's Redis (default: HIVIZ_REDIS_URL)")]


@contextmanager
def _records(redis_url: str | None):
    """The API's records in the farm's Redis, for the operator's token commands; a Redis that
    cannot be reached is one line."""
    import redis

    from api.app.records import Records
    from api.app.settings import ApiSettings

    url = redis_url or ApiSettings().redis
    try:
        yield Records(redis.Redis.from_url(url, decode_responses=True))
    except redis.exceptions.ConnectionError as exc:
        _fail(f"cannot reach Redis at {without_password(url)}: {exc}")


@token_app.command("create")
def token_create(
    tenant: Annotated[str, typer.Option(help="tenant the token acts for")],
    label: Annotated[str, typer.Option(help="a note to tell tokens apart")] = "",
    redis_url: RedisUrlOption = None,
) -> None:
    """Create a bearer token for TENANT; the token is the last line printed (shown only once)."""
    if not re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,63}", tenant):
        raise typer.BadParameter("letters, digits, '_', '.', '-' (up to 64)", param_hint="--tenant")
    with _records(redis_url) as records:
        token = records.create_token(tenant, label)
    typer.echo(f"token for tenant {tenant!r} (stored hashed; this is the only time it is shown):",
               err=True)
    typer.echo(token)


@token_app.command("revoke")
def token_revoke(
    token: Annotated[str | None, typer.Argument(help="the token to revoke")] = None,
    tenant: Annotated[str | None, typer.Option(help="revoke every token of this tenant instead")] = None,
    redis_url: RedisUrlOption = None,
) -> None:
    """Revoke a token (a leaked one), or with --tenant all of a tenant's; effective at once.
    The tenant's jobs, scenes and results stay."""
    if (token is None) == (tenant is None):
        raise typer.BadParameter("give a TOKEN or --tenant NAME, not both", param_hint="TOKEN")
    with _records(redis_url) as records:
        if token is not None:
            owner = records.revoke_token(token.strip())
            if owner is None:
                _fail("no such token (already revoked, or never created here)", 2)
            typer.echo(f"revoked a token of tenant {owner!r}")
        else:
            typer.echo(f"revoked {records.revoke_tokens(tenant)} token(s) of tenant {tenant!r}")


def serve(
    host: Annotated[str | None, typer.Option(help="bind address (default HIVIZ_HOST, 127.0.0.1)")] = None,
    port: Annotated[int | None, typer.Option(help="port (default HIVIZ_PORT, 8000)")] = None,
    no_auth: Annotated[bool, typer.Option(
        "--no-auth", help="single-user mode without tokens (loopback only)")] = False,
    workers: Annotated[int, typer.Option(help="uvicorn worker processes")] = 1,
) -> None:
    """Run the REST API and dashboard (uvicorn)."""
    import os

    import uvicorn
    from pydantic import ValidationError

    from api.app.settings import ApiSettings

    overrides = {k: v for k, v in {"host": host, "port": port}.items() if v is not None}
    if no_auth:
        overrides["no_auth"] = True
    try:
        settings = ApiSettings(**overrides)
    except ValidationError as exc:  # the reasons alone: the input may hold a URL with a password
        _fail("; ".join(e["msg"].removeprefix("Value error, ") for e in exc.errors()), 2)
    # The app is built from the environment in each uvicorn process.
    os.environ.update({"HIVIZ_HOST": settings.host, "HIVIZ_PORT": str(settings.port),
                       "HIVIZ_NO_AUTH": "true" if settings.no_auth else "false"})
    mode = " in SINGLE-USER MODE (no authentication, loopback only)" if settings.no_auth else ""
    typer.echo(f"hiviz API on http://{settings.host}:{settings.port}/{mode}; "
               f"Redis {without_password(settings.redis)}", err=True)
    uvicorn.run("api.app:app", host=settings.host, port=settings.port, workers=workers,
                log_level="info", proxy_headers=False, http=HTTP_PROTOCOL,
                h11_max_incomplete_event_size=MAX_REQUEST_HEAD_BYTES,
                timeout_graceful_shutdown=GRACEFUL_SHUTDOWN_S)


# h11 with caps on a request's head, in bytes (httptools accepted 256 MiB of headers, without a
# token) and in time (api/app/http_protocol.py). deploy/docker/Dockerfile and `hiviz up` run the same.
HTTP_PROTOCOL = "api.app.http_protocol:H11HeadTimeoutProtocol"
MAX_REQUEST_HEAD_BYTES = 64 << 10  # the request line and headers
# A stopping API waits this long for its requests, then closes what is left: the live pages' and
# followers' event streams never end on their own (they reconnect, to another replica if any).
GRACEFUL_SHUTDOWN_S = 5


def _size(text: str) -> tuple[int, int]:
    m = re.fullmatch(r"\s*(\d+)\s*[xX]\s*(\d+)\s*", text)
    if not m:
        raise typer.BadParameter(f"expected WIDTHxHEIGHT, e.g. 512x512, got {text!r}",
                                 param_hint="--size")
    return int(m[1]), int(m[2])


def _frames(text: str) -> list[int]:
    m = re.fullmatch(r"\s*(\d+)\s*(?:-\s*(\d+)\s*)?", text)
    if not m:
        raise typer.BadParameter(f"expected FIRST-LAST or one frame, got {text!r}",
                                 param_hint="--frames")
    first = int(m[1])
    return [first, int(m[2]) if m[2] is not None else first]


def _resolve_scene(client: HivizClient, scene: str) -> str:
    path = Path(scene)
    if path.suffix.lower() in (".pack", ".hvpack", ".npz") and path.is_file():
        _fail(f"{path.name}: the API takes scene files and bundles ({', '.join(BUNDLE_SUFFIXES)}); "
              "render a .pack or .npz on a farm with `hiviz render SCENE --farm redis://HOST:PORT`", 2)
    if path.suffix.lower() in BUNDLE_SUFFIXES and path.is_file():
        from api.cli.bundling import BundleError, temporary_folder, upload_file

        with temporary_folder() as work:
            try:
                upload, referenced = upload_file(path, Path(work))
            except BundleError as exc:
                _fail(str(exc), 2)
            packed = f" and the {referenced} file(s) it references, as {upload.name}," if referenced else ""
            typer.echo(f"uploading {path.name}{packed} ({upload.stat().st_size:,} bytes) ...", err=True)
            out = client.upload_scene(upload, wait=120)
        if out["state"] != "ready":
            _fail(f"scene {out['id']} is still {out['state']}; submit again with it later")
        summary = out.get("summary") or {}
        typer.echo(f"scene {out['id']}: {summary.get('triangles', 0):,} triangles, "
                   f"{summary.get('instances', 0):,} instances, cameras "
                   f"{', '.join(summary.get('cameras', {})) or 'none'}", err=True)
        return out["id"]
    return scene


def submit(
    scene: Annotated[str, typer.Argument(
        metavar="SCENE", help="a bundle to upload (.glb .gltf .usd* .usdz .zip), a scene id, or "
        "office:N / office-flat:N / tower:N")],
    camera: Annotated[Path | None, typer.Option(
        help="camera path JSON (schema version 1); default: the scene's first camera")] = None,
    frames: Annotated[str | None, typer.Option(help="FIRST-LAST (inclusive) or one frame")] = None,
    size: Annotated[str, typer.Option(help="WIDTHxHEIGHT of the full frame")] = "512x512",
    algorithm: Annotated[Algorithm, typer.Option(case_sensitive=False)] = Algorithm.hzb,
    samples: Annotated[int, typer.Option(help="samples per pixel: 1, 4, 16 or 64")] = 1,
    window: Annotated[str, typer.Option(help="window side in pixels (>= 32), or auto")] = "auto",
    chunk: Annotated[int, typer.Option(help="consecutive frames per task")] = 8,
    filter: Annotated[str, typer.Option(help="box or cosine-hump (cosine)")] = "box",
    temporal: Annotated[bool, typer.Option(
        "--temporal/--no-temporal", help="carry each window's visible set to its next frame")] = True,
    priority: Annotated[str, typer.Option(help="high, normal or low")] = "normal",
    outputs: Annotated[str | None, typer.Option(
        help="comma-separated subset of exr,png,work,stats")] = None,
    idempotency_key: Annotated[str | None, typer.Option(
        help="submitting again with the same key returns the same job")] = None,
    wait: Annotated[bool, typer.Option("--wait", help="follow the job to its end")] = False,
    download_to: Annotated[Path | None, typer.Option(
        "--download", help="after --wait, download the results into this folder")] = None,
) -> None:
    """Submit an animation job to the farm through the API; prints the job id last."""
    width, height = _size(size)
    spec: dict = {"width": width, "height": height, "algorithm": algorithm.value,
                  "samples": samples, "chunk": chunk, "filter": filter, "temporal": temporal,
                  "priority": priority,
                  "window": window if window == "auto" else _int(window, "--window")}
    if frames:
        spec["frames"] = _frames(frames)
    if outputs:
        spec["outputs"] = [o.strip() for o in outputs.split(",") if o.strip()]
    if camera is not None:
        try:
            spec["camera"] = json.loads(camera.read_text())
        except (OSError, ValueError) as exc:
            raise typer.BadParameter(f"cannot read {camera}: {exc}", param_hint="--camera")
    with _api() as client:
        try:
            spec["scene"] = _resolve_scene(client, scene)
            job = client.submit(spec, idempotency_key=idempotency_key)
            typer.echo(f"job {job['id']}: {job['progress']['frames_total']} frames, "
                       f"{job['windows_per_frame']} windows of {job['window_size']} px per frame, "
                       f"{job['tasks']} tasks", err=True)
            if wait or download_to:
                job = _follow(client, job)
                if job["state"] != "finished":
                    _fail(f"job {job['id']} {job['state']}: {job.get('reason', '')}")
                if download_to:
                    names = client.download(job["id"], download_to)
                    typer.echo(f"downloaded {len(names)} files into {download_to}", err=True)
        except ApiProblem as exc:
            _problem(exc)
    typer.echo(job["id"])


def _int(text: str, hint: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise typer.BadParameter(f"expected a number or auto, got {text!r}", param_hint=hint)


def _follow(client: HivizClient, job: dict) -> dict:
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeElapsedColumn

    total = job["progress"]["windows_total"]
    seen: set[tuple[int, str]] = set()
    with Progress("[progress.description]{task.description}", BarColumn(), MofNCompleteColumn(),
                  TimeElapsedColumn(), console=Console(stderr=True),
                  disable=not sys.stderr.isatty()) as bar:
        task = bar.add_task(f"job {job['id'][:8]} windows", total=total)
        for event in client.events(job["id"]):
            if event.type == "window":
                seen.add((event.data.get("frame"), event.data.get("window")))
                bar.update(task, completed=len(seen))
            elif event.type == "job" and event.data.get("state") in TERMINAL:
                break
    return client.job(job["id"], patient=True)


def status(
    job_id: Annotated[str, typer.Argument(metavar="JOB")],
    as_json: Annotated[bool, typer.Option("--json", help="print the job record as JSON")] = False,
) -> None:
    """A job's state, progress and ETA."""
    with _api() as client:
        try:
            job = client.job(job_id)
        except ApiProblem as exc:
            _problem(exc)
    if as_json:
        typer.echo(json.dumps(job, indent=2))
        return
    p = job["progress"]
    eta = f", ETA {job['eta_seconds']:.0f} s" if job.get("eta_seconds") is not None else ""
    typer.echo(f"job {job['id']} {job['state']}{': ' + job['reason'] if job['reason'] else ''}")
    typer.echo(f"  scene {job['scene']}, {job['spec']['width']}x{job['spec']['height']}, "
               f"{job['spec']['algorithm']}")
    typer.echo(f"  {p['windows_done']}/{p['windows_total']} windows, "
               f"{p['frames_assembled']}/{p['frames_total']} frames{eta}")


def jobs(state: Annotated[str | None, typer.Option(help="only jobs in this state")] = None,
         limit: Annotated[int, typer.Option(help="at most this many")] = 50) -> None:
    """Your jobs, newest first."""
    with _api() as client:
        try:
            rows = client.jobs(state=state, limit=limit)
        except ApiProblem as exc:
            _problem(exc)
    for j in rows:
        typer.echo(f"{j['id']}  {j['state']:<9}  {100 * j['fraction']:5.1f}%  {j['frames']:>5} "
                   f"frames  {j['scene']}")


def download(job_id: Annotated[str, typer.Argument(metavar="JOB")],
             out: Annotated[Path, typer.Argument(metavar="OUT/", file_okay=False)]) -> None:
    """Download a finished job's results into OUT/ (resumes a partial download)."""
    with _api() as client:
        try:
            names = client.download(job_id, out)
        except ApiProblem as exc:
            _problem(exc)
    typer.echo(f"{len(names)} files in {out}")


def cancel(job_id: Annotated[str, typer.Argument(metavar="JOB")]) -> None:
    """Cancel a job: queued work is dropped, running windows stop at their next frame."""
    with _api() as client:
        try:
            out = client.cancel(job_id)
        except ApiProblem as exc:
            _problem(exc)
    typer.echo(f"job {job_id} {out['state']}")
