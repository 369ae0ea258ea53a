"""Serving a job's result files from storage (any fsspec filesystem) with ETags and byte ranges.

A client never names a path: routes map validated frame numbers and fixed kinds to names of the
storage layout, and a file is served only if it is in the job's own listing.
"""

from __future__ import annotations

import hashlib
import re
from collections.abc import Iterator
from email.utils import formatdate

from fastapi import Request
from fastapi.responses import Response, StreamingResponse

from api.app.errors import RangeNotSatisfiable, ResultNotReady
from worker.storage import Storage

CHUNK = 256 << 10
_RANGE = re.compile(r"^bytes=(\d*)-(\d*)$")


def listed(storage: Storage, rel: str) -> bool:
    folder, _, name = rel.rpartition("/")
    return not name.startswith(".") and name in storage.listdir(folder)


def require_listed(storage: Storage, rel: str, why_missing: str) -> None:
    if not listed(storage, rel):
        raise ResultNotReady(why_missing)


def etag_of(info: dict, path: str) -> str:
    stamp = info.get("ETag") or info.get("etag") or info.get("mtime") or info.get("LastModified")
    digest = hashlib.sha256(f"{path}|{info.get('size')}|{stamp}".encode()).hexdigest()[:32]
    return f'"{digest}"'


def _mtime(info: dict) -> float | None:
    value = info.get("mtime")
    if isinstance(value, (int, float)):
        return float(value)
    modified = info.get("LastModified")
    return modified.timestamp() if hasattr(modified, "timestamp") else None


def _position(digits: str) -> int:
    """A byte position; past 18 digits, beyond any file (int() refuses over 4300 digits)."""
    digits = digits.lstrip("0") or "0"
    return int(digits) if len(digits) <= 18 else 10**18


def parse_range(header: str | None, size: int) -> tuple[int, int] | None:
    """One `bytes=` range as (start, end inclusive); None means serve the whole file (absent,
    unparsable or several ranges, which RFC 9110 lets a server ignore)."""
    if not header:
        return None
    match = _RANGE.match(header.strip())
    if not match or (not match[1] and not match[2]):
        return None
    if match[1]:
        start = _position(match[1])
        end = _position(match[2]) if match[2] else size - 1
        if start >= size or end < start:
            shown = header if len(header) <= 64 else header[:61] + "..."
            raise RangeNotSatisfiable(f"range {shown} is outside the file's {size} bytes",
                                      headers={"Content-Range": f"bytes */{size}"})
        return start, min(end, size - 1)
    suffix = _position(match[2])
    if suffix == 0:
        raise RangeNotSatisfiable("a suffix range of 0 bytes selects nothing",
                                  headers={"Content-Range": f"bytes */{size}"})
    return max(0, size - suffix), size - 1


def _read(storage: Storage, path: str, start: int, length: int) -> Iterator[bytes]:
    with storage.fs.open(path, "rb") as f:
        f.seek(start)
        left = length
        while left > 0:
            chunk = f.read(min(CHUNK, left))
            if not chunk:
                break
            left -= len(chunk)
            yield chunk


def file_response(request: Request, storage: Storage, rel: str, media_type: str,
                  download_name: str | None = None) -> Response:
    path = storage.path(rel)
    info = storage.fs.info(path)
    size = int(info["size"])
    etag = etag_of(info, path)
    headers = {"ETag": etag, "Accept-Ranges": "bytes", "Cache-Control": "private, no-cache"}
    mtime = _mtime(info)
    if mtime is not None:
        headers["Last-Modified"] = formatdate(mtime, usegmt=True)
    if download_name:
        headers["Content-Disposition"] = f'attachment; filename="{download_name}"'
    match = request.headers.get("if-none-match")
    if match and (match.strip() == "*" or etag in [m.strip() for m in match.split(",")]):
        return Response(status_code=304, headers=headers)
    byte_range = parse_range(request.headers.get("range"), size)
    if_range = request.headers.get("if-range")
    if byte_range is not None and if_range is not None and if_range.strip() != etag:
        byte_range = None  # the client's copy is stale: send it the whole new file
    status, start, length = 200, 0, size
    if byte_range is not None:
        start, end = byte_range
        status, length = 206, end - start + 1
        headers["Content-Range"] = f"bytes {start}-{end}/{size}"
    headers["Content-Length"] = str(length)
    if request.method == "HEAD":
        return Response(status_code=status, headers=headers, media_type=media_type)
    return StreamingResponse(_read(storage, path, start, length), status_code=status,
                             headers=headers, media_type=media_type)
