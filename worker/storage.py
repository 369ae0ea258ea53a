"""Where a job's results live, through fsspec (DESIGN.md "Storage").

Layout under one prefix per job (`<storage>/jobs/<id>/`, or the OUT/ folder of a local render):

    job.json  plan.json  windows.json  archive.zip  report.html
    frames/<frame>.exr  frames/<frame>.png  work/<frame>.png  work/<frame>.exr  stats/<frame>.json
    timing/<frame>.json          per-window timings of one frame (merged into windows.json)
    parts/<frame>/<window>.part  a rendered window, until its frame is assembled

A reader (or a retried task) never sees half a file: on a local folder every write goes to a
temporary name first and is then renamed into place (object stores: below). Results that are a
pure function of the job (window parts, frames) are published *write-once*: if the final name
exists, the new copy is dropped, so a late duplicate of a task never replaces what is there. On
a local folder that is `link()` (atomic, fails if the name exists). On object stores a PUT is
atomic already (an object appears whole or not at all, multipart uploads included), and a
"rename" is a copy and a delete, so an object is PUT at its final name directly, after an
existence check when write-once (two racing duplicates then write the same bytes): two requests
per result instead of four or five.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import shutil
import tempfile
import uuid
import zipfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any, BinaryIO

import fsspec
import numpy as np
from fsspec.implementations.local import LocalFileSystem

FRAME_DIGITS = 4
# A window part: magic, header length, JSON header (array table + metadata), raw arrays. Cheaper
# than .npz, whose zip CRC runs over every byte of a part that lives only until assembly.
PART_SUFFIX = ".part"
PART_MAGIC = b"HVPART1\0"
# Result files whose format compresses already: archive.zip stores them as they are.
COMPRESSED_SUFFIXES = (".exr", ".png", ".zip", ".npz", ".gz", ".jpg", ".jpeg")


def frame_name(frame: int) -> str:
    return f"{frame:0{FRAME_DIGITS}d}"


def pack_part(arrays: dict[str, np.ndarray], meta: dict) -> bytes:
    table, chunks, offset = {}, [], 0
    for name, array in arrays.items():
        data = np.ascontiguousarray(array)
        table[name] = {"dtype": data.dtype.str, "shape": list(data.shape), "offset": offset}
        chunks.append(data.tobytes())
        offset += data.nbytes
    header = json.dumps({"arrays": table, "meta": meta}).encode()
    return b"".join([PART_MAGIC, len(header).to_bytes(8, "little"), header, *chunks])


def unpack_part(blob: bytes) -> tuple[dict[str, np.ndarray], dict]:
    if blob[:8] != PART_MAGIC:
        raise ValueError("not a window part (bad magic)")
    length = int.from_bytes(blob[8:16], "little")
    header = json.loads(blob[16:16 + length])
    base = 16 + length
    arrays = {}
    for name, entry in header["arrays"].items():
        dtype = np.dtype(entry["dtype"])
        count = int(np.prod(entry["shape"], dtype=np.int64))
        start = base + entry["offset"]
        arrays[name] = np.frombuffer(blob, dtype, count, start).reshape(entry["shape"])
    return arrays, header["meta"]


class Storage:
    """A folder in some filesystem: relative paths in, atomic writes out."""

    def __init__(self, url: str, options: dict | None = None):
        self.url = url
        self.fs, self.root = fsspec.core.url_to_fs(url, **(options or {}))
        self.root = self.root.rstrip("/")
        self.local = isinstance(self.fs, LocalFileSystem)
        self.options = options or {}

    def child(self, rel: str) -> Storage:
        sub = Storage.__new__(Storage)
        sub.url, sub.fs, sub.local, sub.options = self.url, self.fs, self.local, self.options
        sub.root = self.path(rel)
        return sub

    def path(self, rel: str) -> str:
        return f"{self.root}/{rel}" if rel else self.root

    # -- reading ---------------------------------------------------------------------------
    def exists(self, rel: str) -> bool:
        return self.fs.exists(self.path(rel))

    def read_bytes(self, rel: str) -> bytes:
        return self.fs.cat_file(self.path(rel))

    def read_json(self, rel: str) -> Any:
        return json.loads(self.read_bytes(rel))

    def list(self, rel: str = "") -> list[str]:
        """Relative paths of all files under `rel` (recursively), sorted."""
        base = self.path(rel)
        if not self.fs.exists(base):
            return []
        found = self.fs.find(base)
        return sorted(p[len(self.root) + 1:] for p in found)

    def listdir(self, rel: str = "") -> list[str]:
        base = self.path(rel)
        if not self.fs.exists(base):
            return []
        return sorted(p.rstrip("/").rsplit("/", 1)[-1] for p in self.fs.ls(base, detail=False))

    # -- writing ---------------------------------------------------------------------------
    def write_bytes(self, rel: str, data: bytes, *, once: bool = False) -> bool:
        """Write `data` at `rel` via a temporary name. With `once`, keep an existing file.

        Returns whether this call's bytes are now at `rel`.
        """
        final = self.path(rel)
        if not self.local:
            if once and self.fs.exists(final):
                return False
            self.fs.pipe_file(final, data)  # atomic: see the module docstring
            return True
        parent = final.rsplit("/", 1)[0]
        self.fs.makedirs(parent, exist_ok=True)
        tmp = f"{parent}/.tmp-{uuid.uuid4().hex}-{final.rsplit('/', 1)[-1]}"
        with self._removed_on_failure(tmp):
            self.fs.pipe_file(tmp, data)
            return self._publish(tmp, final, once)

    def write_json(self, rel: str, obj: Any, *, once: bool = False) -> bool:
        return self.write_bytes(rel, json.dumps(obj, indent=1, sort_keys=True).encode(), once=once)

    def put_file(self, local_path: str | Path, rel: str, *, once: bool = False) -> bool:
        final = self.path(rel)
        if not self.local:
            if once and self.fs.exists(final):
                return False
            self.fs.put_file(str(local_path), final)  # atomic: see the module docstring
            return True
        parent = final.rsplit("/", 1)[0]
        self.fs.makedirs(parent, exist_ok=True)
        tmp = f"{parent}/.tmp-{uuid.uuid4().hex}-{final.rsplit('/', 1)[-1]}"
        with self._removed_on_failure(tmp):
            shutil.copyfile(local_path, tmp)
            return self._publish(tmp, final, once)

    @contextlib.contextmanager
    def open_write(self, rel: str) -> Iterator[BinaryIO]:
        """A file written in pieces that appears at `rel` only whole: on a local store under a
        temporary name in `.staging` (where a killed writer's leftovers are swept at the job's
        end), renamed into place; on an object store as an upload in parts that is completed
        only when the writer finished, and aborted otherwise. Nothing is staged on local disk
        for an object store, however large the file."""
        final = self.path(rel)
        if self.local:
            scratch = f"{self.root}/.staging"
            self.fs.makedirs(scratch, exist_ok=True)
            self.fs.makedirs(final.rsplit("/", 1)[0], exist_ok=True)
            tmp = f"{scratch}/.tmp-{uuid.uuid4().hex}-{final.rsplit('/', 1)[-1]}"
            with self._removed_on_failure(tmp):
                with open(tmp, "wb") as f:
                    yield f
                os.replace(tmp, final)
            return
        f = self.fs.open(final, "wb", autocommit=False)
        try:
            yield f
            f.close()
            f.commit()
        except BaseException:
            f.discard()  # aborts the upload in parts; closed, or a later close() would start one
            f.closed = True
            raise
        finally:
            # fsspec keeps every file opened without autocommit for a transaction that never comes
            with contextlib.suppress(ValueError):
                self.fs.transaction.files.remove(f)

    @staticmethod
    @contextlib.contextmanager
    def _removed_on_failure(tmp: str):
        """A temporary file a failed write (a full disk) leaves is removed, not left for good."""
        try:
            yield
        except BaseException:
            with contextlib.suppress(OSError):
                os.unlink(tmp)
            raise

    def _publish(self, tmp: str, final: str, once: bool) -> bool:
        """A local temporary file into place: replaced, or linked once (never clobbers)."""
        if not once:
            os.replace(tmp, final)
            return True
        try:
            os.link(tmp, final)
            return True
        except FileExistsError:
            return False
        finally:
            os.unlink(tmp)

    def delete(self, rel: str, recursive: bool = True) -> None:
        if self.exists(rel):
            try:
                self.fs.rm(self.path(rel), recursive=recursive)
            except FileNotFoundError:
                pass  # deleted meanwhile by another process (two horses dropping parts/)

    def get_file(self, rel: str, local_path: str | Path) -> None:
        self.fs.get_file(self.path(rel), str(local_path))

    @contextmanager
    def staging_dir(self) -> Iterator[Path]:
        """A local scratch folder; on a local store it is on the same disk, so renames stay cheap.
        The shared `.staging` folder stays while stagings may run (removing it when empty raced
        with another process's next staging); the archive, a job's last result, removes it with
        whatever is in it (a staging still running then is a stale duplicate's: it fails)."""
        if self.local:
            scratch = Path(self.root) / ".staging"
            scratch.mkdir(parents=True, exist_ok=True)
            tmp = Path(tempfile.mkdtemp(dir=scratch))
        else:
            tmp = Path(tempfile.mkdtemp(prefix="hiviz-"))
        try:
            yield tmp
        finally:
            shutil.rmtree(tmp, ignore_errors=True)

    def drop_staging(self) -> None:
        """Remove the `.staging` folder once no staging is left to run (a finished job), with
        what killed writers left in it (an assembly's horse killed mid-write left its scratch
        files there for good)."""
        if self.local:
            shutil.rmtree(Path(self.root) / ".staging", ignore_errors=True)

    def publish_tree(self, local_dir: Path, *, once: bool = False) -> list[str]:
        """Publish every file under a local folder at the same relative paths."""
        written = []
        for path in sorted(p for p in local_dir.rglob("*") if p.is_file()):
            rel = path.relative_to(local_dir).as_posix()
            final = self.path(rel)
            self.fs.makedirs(final.rsplit("/", 1)[0], exist_ok=True)
            if self.local:
                tmp = path  # already on this disk: rename it in directly
                if once:
                    try:
                        os.link(tmp, final)
                    except FileExistsError:
                        continue
                else:
                    os.replace(tmp, final)
            else:
                self.put_file(path, rel, once=once)
            written.append(rel)
        return written


class _MemberWindow:
    """A stream ZipFile may seek back in, over one it may not (an object store's multipart
    upload): what was written since the last commit() is kept in memory, where ZipFile goes back
    to put a member's sizes and CRC in its local header. Without it ZipFile wrote every member
    to such a stream with a data descriptor after it instead, which Java's ZipInputStream
    refuses on stored members (EXR, PNG). Commit after each member: it holds one at a time."""

    def __init__(self, out: BinaryIO):
        self._out, self._base, self._window = out, 0, io.BytesIO()

    def write(self, data) -> int:
        return self._window.write(data)

    def tell(self) -> int:
        return self._base + self._window.tell()

    def seek(self, offset: int, whence: int = os.SEEK_SET) -> int:
        if whence != os.SEEK_SET or offset < self._base:
            raise OSError("only within the current member")
        self._window.seek(offset - self._base)
        return offset

    def flush(self) -> None:
        pass

    def commit(self) -> None:
        with self._window.getbuffer() as data:  # released even if the write fails
            self._out.write(data)
            self._base += len(data)
        self._window = io.BytesIO()


class JobStore:
    """One job's folder, with the names of DESIGN.md's layout."""

    def __init__(self, storage: Storage):
        self.storage = storage

    @staticmethod
    def for_job(storage_url: str, job_id: str, options: dict | None = None) -> JobStore:
        return JobStore(Storage(storage_url, options).child(f"jobs/{job_id}"))

    @staticmethod
    def at(url_or_path: str | Path, options: dict | None = None) -> JobStore:
        return JobStore(Storage(str(url_or_path), options))

    # -- window parts ----------------------------------------------------------------------
    @staticmethod
    def part_name(frame: int, window_key: str) -> str:
        return f"parts/{frame_name(frame)}/{window_key}{PART_SUFFIX}"

    def write_part(self, frame: int, window_key: str, arrays: dict[str, np.ndarray],
                   meta: dict) -> bool:
        """Store a rendered window once; a duplicate of a result already there is dropped."""
        return self.storage.write_bytes(self.part_name(frame, window_key), pack_part(arrays, meta),
                                        once=True)

    def read_part(self, frame: int, window_key: str) -> tuple[dict[str, np.ndarray], dict]:
        return unpack_part(self.storage.read_bytes(self.part_name(frame, window_key)))

    def parts_done(self, frame: int) -> set[str]:
        return {name[:-len(PART_SUFFIX)] for name in self.storage.listdir(f"parts/{frame_name(frame)}")
                if name.endswith(PART_SUFFIX) and not name.startswith(".")}

    def drop_parts(self, frame: int) -> None:
        self.storage.delete(f"parts/{frame_name(frame)}")

    # -- per-frame results -----------------------------------------------------------------
    def frame_assembled(self, frame: int) -> bool:
        return self.storage.exists(f"timing/{frame_name(frame)}.json")

    def write_timing(self, frame: int, records: list[dict]) -> None:
        # Written last when a frame is assembled: its presence means the frame is complete.
        self.storage.write_json(f"timing/{frame_name(frame)}.json", records, once=True)

    def read_timing(self, frame: int) -> list[dict]:
        return self.storage.read_json(f"timing/{frame_name(frame)}.json")

    # -- job files -------------------------------------------------------------------------
    def write_archive(self) -> None:
        """`archive.zip` of every result (not parts or scratch), written straight to its place
        (Storage.open_write: whole or not at all, with no local copy, which on an object store
        had to fit the worker's scratch disk). Members compressed already (EXR, PNG, zips) are
        stored, the rest (JSON, HTML) deflated."""
        with self.storage.open_write("archive.zip") as out:
            # A local file seeks itself: no window (which holds a member in memory once more).
            window = None if self.storage.local else _MemberWindow(out)
            with zipfile.ZipFile(window or out, "w", zipfile.ZIP_DEFLATED) as zf:
                for rel in self.storage.list():
                    top = rel.split("/", 1)[0]
                    if top in ("parts", ".staging") or rel == "archive.zip" or "/.tmp-" in f"/{rel}":
                        continue
                    packed = zipfile.ZIP_STORED if rel.endswith(COMPRESSED_SUFFIXES) else None
                    # Whole reads: ZipFile.write streams in 8 KiB pieces, twice the CPU here.
                    zf.writestr(rel, self.storage.read_bytes(rel), compress_type=packed)
                    if window:
                        window.commit()
            if window:
                window.commit()  # the central directory
        self.storage.drop_staging()  # the job's last result: the scratch folder goes
