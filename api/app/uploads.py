"""Receiving a scene bundle: streamed to a local file while hashed and counted, never whole in
memory, refused (413) from Content-Length before reading, or as soon as the stream passes the
limit. Raw bodies (`application/octet-stream`, `?filename=`) and multipart (`file` field) alike.
"""

from __future__ import annotations

import dataclasses
import hashlib
import re
from dataclasses import dataclass
from pathlib import Path

import anyio
from fastapi import Request
from python_multipart.multipart import MultipartParser, parse_options_header

from api.app.errors import InvalidRequest, PayloadTooLarge, SceneRejected, UnsupportedMediaType

# Bundles we ingest; a scene pack is made by ingest, never taken from a client (it is mapped
# straight into the renderer, so it gets no sandboxed parse).
BUNDLE_SUFFIXES = (".glb", ".gltf", ".usd", ".usda", ".usdc", ".usdz", ".zip")
MULTIPART_OVERHEAD = 64 << 10  # boundaries and part headers around the file
WRITE_BATCH = 1 << 20
_SAFE_NAME = re.compile(r"[^A-Za-z0-9._-]+")


@dataclass
class Upload:
    path: Path
    filename: str
    suffix: str
    sha256: str
    size: int


def clean_filename(name: str | None) -> str:
    """The last path component, with anything but letters, digits, `.`, `_` and `-` replaced."""
    base = re.split(r"[\\/]", name or "")[-1].strip()
    base = _SAFE_NAME.sub("_", base)[:120].lstrip(".")
    if not base:
        raise InvalidRequest("give the bundle's file name (`?filename=scene.glb`, or the "
                             "multipart part's filename)")
    suffix = Path(base).suffix.lower()
    if suffix == ".pack" or suffix == ".hvpack":
        raise SceneRejected(f"{base}: scene packs are made by ingest; upload the glTF or USD "
                            "bundle instead", code="unsupported_format")
    if suffix not in BUNDLE_SUFFIXES:
        raise SceneRejected(f"{base}: unsupported extension {suffix or '(none)'!r}; expected one "
                            f"of {', '.join(BUNDLE_SUFFIXES)}", code="unsupported_format")
    return base


class _Sink:
    """Hash, count and batch bytes into a file; raise 413 past `limit`."""

    def __init__(self, path: Path, limit: int):
        self.path, self.limit = path, limit
        self.file = open(path, "wb")  # noqa: SIM115 - closed by close()
        self.hash = hashlib.sha256()
        self.size = 0
        self.buffer = bytearray()

    def add(self, data: bytes) -> None:
        self.size += len(data)
        if self.size > self.limit:
            raise PayloadTooLarge(f"the bundle is over the upload limit of {self.limit:,} bytes",
                                  limit=self.limit)
        self.hash.update(data)
        self.buffer += data

    async def flush(self, force: bool = False) -> None:
        if self.buffer and (force or len(self.buffer) >= WRITE_BATCH):
            chunk, self.buffer = bytes(self.buffer), bytearray()
            await anyio.to_thread.run_sync(self.file.write, chunk)

    def close(self) -> None:
        self.file.close()


def check_declared_length(request: Request, limit: int) -> None:
    declared = request.headers.get("content-length")
    if declared is not None:
        try:
            n = int(declared)
        except ValueError:
            raise InvalidRequest("Content-Length is not a number") from None
        if n > limit:
            raise PayloadTooLarge(f"Content-Length {n:,} is over the upload limit of "
                                  f"{limit:,} bytes", limit=limit)


async def receive_upload(request: Request, dest_dir: Path, limit: int,
                         filename: str | None) -> Upload:
    ctype, params = parse_options_header(request.headers.get("content-type", ""))
    ctype = ctype.decode().lower()
    if ctype == "multipart/form-data":
        check_declared_length(request, limit + MULTIPART_OVERHEAD)
        return await _receive_multipart(request, dest_dir, limit, params.get(b"boundary"))
    if ctype != "application/octet-stream":
        raise UnsupportedMediaType(
            f"send the bundle as application/octet-stream (with ?filename=) or as the `file` "
            f"field of multipart/form-data, not {ctype or 'no Content-Type'}")
    check_declared_length(request, limit)
    name = clean_filename(filename)
    sink = _Sink(dest_dir / "upload.bin", limit)
    try:
        async for chunk in request.stream():
            sink.add(chunk)
            await sink.flush()
        await sink.flush(force=True)
    finally:
        sink.close()
    return _finish(sink, name)


async def _receive_multipart(request: Request, dest_dir: Path, limit: int,
                             boundary: bytes | None) -> Upload:
    if not boundary:
        raise InvalidRequest("multipart/form-data without a boundary")
    if len(boundary) > 70:  # (a 5,000-character one was a 500 from the parser)
        raise InvalidRequest("a multipart boundary is at most 70 characters (RFC 2046)")
    part: dict = {"headers": {}, "field": b"", "value": b""}
    found: dict = {}
    sink: _Sink | None = None
    total = {"n": 0}

    def on_part_begin():
        part["headers"] = {}
        part["field"] = b""

    # A header's name and value may each come in several callbacks (split across the body's
    # chunks): both accumulate until the header ends.
    def on_header_field(data, start, end):
        part["field"] += data[start:end].lower()

    def on_header_value(data, start, end):
        part["headers"][part["field"]] = part["headers"].get(part["field"], b"") + data[start:end]

    def on_header_end():
        part["field"] = b""

    def on_headers_finished():
        nonlocal sink
        _, opts = parse_options_header(part["headers"].get(b"content-disposition", b""))
        part["name"] = opts.get(b"name", b"").decode(errors="replace")
        if part["name"] == "file":
            if "file" in found:
                raise InvalidRequest("send one `file` part")
            found["file"] = clean_filename(opts.get(b"filename", b"").decode(errors="replace"))
            sink = _Sink(dest_dir / "upload.bin", limit)

    def on_part_data(data, start, end):
        if part.get("name") == "file" and sink is not None:
            sink.add(data[start:end])
        else:  # other fields are ignored, but may not be used to smuggle a large body
            total["n"] += end - start
            if total["n"] > MULTIPART_OVERHEAD:
                raise PayloadTooLarge("form fields other than `file` are over 64 KiB")

    def on_part_end():
        if part.get("name") == "file":
            found["file_ended"] = True
        part["name"] = None

    def on_end():
        found["closed"] = True

    parser = MultipartParser(boundary, {
        "on_part_begin": on_part_begin, "on_header_field": on_header_field,
        "on_header_value": on_header_value, "on_header_end": on_header_end,
        "on_headers_finished": on_headers_finished,
        "on_part_data": on_part_data, "on_part_end": on_part_end, "on_end": on_end})
    try:
        async for chunk in request.stream():
            try:
                parser.write(chunk)
            except (PayloadTooLarge, InvalidRequest, SceneRejected):
                raise
            except Exception as exc:  # python-multipart's parse errors
                raise InvalidRequest(f"malformed multipart body: {exc}") from exc
            if sink is not None:
                await sink.flush()
        try:
            parser.finalize()
        except Exception as exc:  # python-multipart's parse errors
            raise InvalidRequest(f"malformed multipart body: {exc}") from exc
        if sink is None:
            raise InvalidRequest("the multipart body has no `file` part")
        # finalize() does not check that the body was whole: a connection cut inside the file
        # part would store half a bundle.
        if not (found.get("file_ended") and found.get("closed")):
            raise InvalidRequest("the multipart body ends before its closing boundary: the "
                                 "upload was cut off")
        await sink.flush(force=True)
    finally:
        if sink is not None:
            sink.close()
    return _finish(sink, found["file"])


def _finish(sink: _Sink, name: str) -> Upload:
    if sink.size == 0:
        raise SceneRejected(f"{name}: the bundle is empty", code="malformed")
    suffix = Path(name).suffix.lower()
    final = sink.path.with_name(f"bundle{suffix}")
    sink.path.rename(final)
    return Upload(final, name, suffix, sink.hash.hexdigest(), sink.size)


def precheck(upload: Upload) -> Upload:
    """Refusals that need no parse: magic bytes against the extension, and a zip's directory
    (entry names, links, counts, declared sizes). Everything else is ingest's, in its sandbox.

    Returns the upload as stored: bundles are kept by content (sha256), except a zip with
    several scene files at its top, whose name picks its scene: it is kept by content and
    name, or the same bytes uploaded as a.zip then b.zip would both be a's scene."""
    from api.tasks import bundle_name
    from renderer.ingest.bundle import open_checked_zip, sniff, top_scene_files
    from renderer.ingest.errors import IngestError
    from renderer.ingest.limits import IngestLimits

    try:
        kind = sniff(upload.path)
        if kind in ("zip", "usdz"):
            with open_checked_zip(upload.path, IngestLimits(), shown_as=upload.filename) as archive:
                names = [i.filename for i in archive.infolist() if not i.is_dir()]
            if kind == "zip" and len(top_scene_files(names)) > 1:
                stem = Path(bundle_name(upload.filename, upload.suffix)).stem  # as ingest names it
                key = hashlib.sha256(f"{upload.sha256}\n{stem}".encode()).hexdigest()
                return dataclasses.replace(upload, sha256=key)
    except IngestError as exc:
        message = exc.message.replace("bundle" + upload.suffix, upload.filename)
        raise SceneRejected(message, code=exc.code) from exc
    return upload
