"""A Python client of the hiviz REST API (httpx). Reads HIVIZ_API_URL and HIVIZ_TOKEN.

    client = HivizClient()
    scene = client.upload_scene("shot.glb", wait=120)          # ingested, or ApiProblem
    job = client.submit({"scene": scene["id"], "frames": [0, 47], "width": 512, "height": 512})
    for event in client.events(job["id"]): ...                  # server-sent events, in order
    client.download(job["id"], "out/")                          # archive.zip, resumable, unpacked
"""

from __future__ import annotations

import json
import os
import time
import zipfile
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Self

import httpx

DEFAULT_URL = "http://127.0.0.1:8000"
TERMINAL = ("finished", "failed", "cancelled")
# Following a job (its event stream, its record at the end) rides out the API or its Redis
# restarting, for this long:
# the job goes on meanwhile, and a client that gave up would only leave it behind.
OUTAGE_S = 120.0
UNAVAILABLE = (502, 503, 504)  # a proxy without its API, an API without its Redis


def _passing(exc: Exception) -> bool:
    """Whether a failed request may be tried again: the API could not be reached or answered
    that it cannot serve for now (not a refusal of the request)."""
    return isinstance(exc, httpx.TransportError) or (isinstance(exc, ApiProblem) and exc.status in UNAVAILABLE)


class ApiProblem(Exception):
    """An error answer of the API (an RFC 9457 problem document)."""

    def __init__(self, status: int, problem: dict[str, Any]):
        self.status = status
        self.problem = problem
        self.type = problem.get("type", "")
        self.detail = problem.get("detail", "")
        super().__init__(f"HTTP {status} {problem.get('title', '')}: {self.detail}".strip())


@dataclass
class Event:
    id: str
    type: str
    data: dict[str, Any]


class HivizClient:
    def __init__(self, url: str | None = None, token: str | None = None, timeout: float = 60.0,
                 transport: httpx.BaseTransport | None = None):
        self.url = (url or os.environ.get("HIVIZ_API_URL") or DEFAULT_URL).rstrip("/")
        token = token if token is not None else os.environ.get("HIVIZ_TOKEN")
        headers = {"Authorization": f"Bearer {token}"} if token else {}
        self.http = httpx.Client(base_url=self.url, headers=headers, timeout=timeout,
                                 transport=transport)

    def close(self) -> None:
        self.http.close()

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- plumbing ----------------------------------------------------------------------------
    def _check(self, response: httpx.Response) -> httpx.Response:
        if response.status_code >= 400:
            try:
                problem = response.json()
            except ValueError:
                problem = {"title": response.reason_phrase, "detail": response.text[:500]}
            raise ApiProblem(response.status_code, problem)
        return response

    def _json(self, method: str, path: str, patient: bool = False, **kwargs) -> Any:
        """The answer's JSON. `patient` (reads of a job being followed): an unreachable or
        unavailable API is asked again for up to OUTAGE_S. A one-off command fails at once."""
        patient = patient and method == "GET"  # a write may have been done before its answer was lost
        give_up = time.monotonic() + OUTAGE_S
        while True:
            try:
                response = self._check(self.http.request(method, path, **kwargs))
                return response.json() if response.content else None
            except (httpx.TransportError, ApiProblem) as exc:
                if not patient or not _passing(exc) or time.monotonic() > give_up:
                    raise
                time.sleep(1.0)

    # -- scenes ------------------------------------------------------------------------------
    def upload_scene(self, path: str | os.PathLike, wait: float = 0.0) -> dict[str, Any]:
        """Upload a bundle (streamed from disk); with `wait`, until ingested (422 if refused)."""
        path = Path(path)
        with open(path, "rb") as f:
            return self._json("POST", "/v1/scenes", content=f,
                              params={"filename": path.name, "wait": wait},
                              headers={"Content-Type": "application/octet-stream",
                                       "Content-Length": str(path.stat().st_size)},
                              timeout=max(60.0, wait + 60.0))

    def scene(self, scene_id: str) -> dict[str, Any]:
        return self._json("GET", f"/v1/scenes/{scene_id}")

    def scenes(self) -> list[dict[str, Any]]:
        return self._json("GET", "/v1/scenes")["scenes"]

    def delete_scene(self, scene_id: str) -> None:
        self._json("DELETE", f"/v1/scenes/{scene_id}")

    # -- jobs --------------------------------------------------------------------------------
    def submit(self, spec: dict[str, Any], idempotency_key: str | None = None) -> dict[str, Any]:
        headers = {"Idempotency-Key": idempotency_key} if idempotency_key else {}
        return self._json("POST", "/v1/jobs", json=spec, headers=headers)

    def job(self, job_id: str, patient: bool = False) -> dict[str, Any]:
        return self._json("GET", f"/v1/jobs/{job_id}", patient=patient)

    def jobs(self, state: str | None = None, limit: int = 100) -> list[dict[str, Any]]:
        params = {"limit": limit, **({"state": state} if state else {})}
        return self._json("GET", "/v1/jobs", params=params)["jobs"]

    def control(self, job_id: str, verb: str) -> dict[str, Any]:
        return self._json("POST", f"/v1/jobs/{job_id}/{verb}")

    def cancel(self, job_id: str) -> dict[str, Any]:
        return self.control(job_id, "cancel")

    def pause(self, job_id: str) -> dict[str, Any]:
        return self.control(job_id, "pause")

    def resume(self, job_id: str) -> dict[str, Any]:
        return self.control(job_id, "resume")

    def retry(self, job_id: str) -> dict[str, Any]:
        return self.control(job_id, "retry")

    def delete_job(self, job_id: str) -> None:
        self._json("DELETE", f"/v1/jobs/{job_id}")

    def workers(self) -> list[dict[str, Any]]:
        return self._json("GET", "/v1/workers")["workers"]

    # -- following ---------------------------------------------------------------------------
    def events(self, job_id: str, after: str | None = None,
               timeout: float | None = None) -> Iterator[Event]:
        """The job's events, history first, until its terminal state (reconnecting if cut)."""
        last, lost_since = after, None
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            headers = {"Accept": "text/event-stream", **({"Last-Event-ID": last} if last else {})}
            try:
                with self.http.stream("GET", f"/v1/jobs/{job_id}/events", headers=headers,
                                      timeout=httpx.Timeout(30.0, read=60.0)) as response:
                    self._check_stream(response)
                    lost_since = None
                    for event in parse_sse(response.iter_lines()):
                        last = event.id or last
                        yield event
                        if deadline is not None and time.monotonic() > deadline:
                            raise TimeoutError(f"job {job_id} not done after {timeout} s")
                # The server ends the stream after the terminal state, and also when it lost its
                # Redis mid-stream: only the job's own state tells the two apart.
                if self.job(job_id, patient=True)["state"] in TERMINAL:
                    return
                time.sleep(1.0)
            except (httpx.TransportError, ApiProblem) as exc:
                # Cut, or the API (or its Redis) restarting: reconnect from the last event seen.
                now = time.monotonic()
                lost_since = now if lost_since is None else lost_since
                if not _passing(exc) or now - lost_since > OUTAGE_S:
                    raise
                if deadline is not None and now > deadline:
                    raise TimeoutError(f"job {job_id} not done after {timeout} s") from None
                time.sleep(1.0)

    def _check_stream(self, response: httpx.Response) -> None:
        if response.status_code >= 400:
            response.read()
            self._check(response)

    def wait(self, job_id: str, on_event: Callable[[Event], None] | None = None,
             timeout: float | None = None) -> dict[str, Any]:
        """Follow the job to its end; returns its final record."""
        for event in self.events(job_id, timeout=timeout):
            if on_event:
                on_event(event)
        return self.job(job_id, patient=True)

    # -- results -----------------------------------------------------------------------------
    def download_file(self, job_id: str, rel: str, target: str | os.PathLike) -> Path:
        """One result file, resumed with a Range request if a partial copy is there."""
        target = Path(target)
        part = target.with_name(target.name + ".part")
        target.parent.mkdir(parents=True, exist_ok=True)
        have = part.stat().st_size if part.exists() else 0
        etag_file = part.with_name(part.name + ".etag")
        headers = {}
        if have and etag_file.exists():
            headers = {"Range": f"bytes={have}-", "If-Range": etag_file.read_text()}
        with self.http.stream("GET", f"/v1/jobs/{job_id}/{rel}", headers=headers,
                              timeout=httpx.Timeout(60.0, read=300.0)) as response:
            if response.status_code == 416:
                have, headers = 0, {}
            self._check_stream(response)
            mode = "ab" if response.status_code == 206 else "wb"
            if response.headers.get("etag"):
                etag_file.write_text(response.headers["etag"])
            with open(part, mode) as f:
                f.writelines(response.iter_bytes())
        os.replace(part, target)
        etag_file.unlink(missing_ok=True)
        return target

    def download(self, job_id: str, out_dir: str | os.PathLike) -> list[str]:
        """All results of a finished job into `out_dir` (archive.zip, unpacked)."""
        out = Path(out_dir)
        archive = self.download_file(job_id, "archive.zip", out / "archive.zip")
        with zipfile.ZipFile(archive) as zf:
            names = [n for n in zf.namelist() if not n.startswith("/") and ".." not in Path(n).parts]
            for name in names:
                zf.extract(name, out)
        return sorted(names)


def parse_sse(lines: Iterator[str]) -> Iterator[Event]:
    """Server-sent events from a text stream (the subset the API sends: id, event, data)."""
    eid, kind, data = "", "message", []
    for line in lines:
        if line == "":
            if data:
                yield Event(eid, kind, json.loads("\n".join(data)))
            kind, data = "message", []
            continue
        if line.startswith(":"):
            continue
        field, _, value = line.partition(":")
        value = value.removeprefix(" ")
        if field == "id":
            eid = value
        elif field == "event":
            kind = value
        elif field == "data":
            data.append(value)
