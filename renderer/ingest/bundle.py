"""Untrusted bundles: format sniffing, capped zip extraction, and references confined to the bundle.

A bundle is one scene file (its folder is the bundle root) or a `.zip` / `.usdz` extracted into a
fresh folder. Every file the loaders open goes through `Bundle.resolve` and `Bundle.read_bytes`:
a reference is refused (never opened) when it has a scheme, is absolute, climbs out of the root,
or passes through a symbolic link. Symlinks are checked with lstat, which never opens the target.
"""

from __future__ import annotations

import os
import re
import stat
import zipfile
from dataclasses import dataclass
from pathlib import Path

from renderer.ingest.errors import (
    LimitExceeded,
    MagicMismatch,
    MalformedFile,
    MissingReference,
    UnsafeReference,
    UnsupportedFormat,
)
from renderer.ingest.limits import IngestLimits

SCENE_KINDS = {".glb": "glb", ".gltf": "gltf", ".usd": "usd", ".usda": "usda", ".usdc": "usdc",
               ".usdz": "usdz", ".zip": "zip", ".pack": "pack"}
PACK_MAGIC = b"HIVIZPK\x00"
_SCHEME = re.compile(r"^[A-Za-z][A-Za-z0-9+.\-]*:")
_CHUNK = 1 << 20


def sniff(path: Path) -> str:
    """The scene kind of `path`, after checking its first bytes against its extension."""
    kind = SCENE_KINDS.get(path.suffix.lower())
    if kind is None:
        raise UnsupportedFormat(
            f"{path.name}: unsupported extension {path.suffix!r}; expected one of "
            + ", ".join(sorted(SCENE_KINDS)))
    with open_confined_fd(path) as f:
        head = f.read(16)
    usd_text, usd_crate = head.startswith(b"#usda"), head.startswith(b"PXR-USDC")
    ok = {
        "glb": head.startswith(b"glTF"),
        "gltf": head.lstrip(b"\xef\xbb\xbf \t\r\n").startswith(b"{"),
        "usda": usd_text, "usdc": usd_crate, "usd": usd_text or usd_crate,
        "usdz": head.startswith(b"PK\x03\x04"), "zip": head.startswith(b"PK\x03\x04"),
        "pack": head.startswith(PACK_MAGIC),
    }[kind]
    if not ok:
        raise MagicMismatch(
            f"{path.name}: its first bytes {head[:8]!r} are not those of a {path.suffix} file; "
            "rename it to its real format or re-export it")
    if kind == "usd":
        kind = "usda" if usd_text else "usdc"
    return kind


class open_confined_fd:
    """`open(path, 'rb')` that refuses to follow a symlink in the last component."""

    def __init__(self, path: Path):
        self.path = path

    def __enter__(self):
        try:
            fd = os.open(self.path, os.O_RDONLY | os.O_NOFOLLOW | getattr(os, "O_CLOEXEC", 0))
        except OSError as exc:
            if os.path.islink(self.path):
                raise UnsafeReference(str(self.path.name), "it is a symbolic link") from exc
            raise MissingReference(f"{self.path.name}: cannot open ({exc.strerror})") from exc
        self.file = os.fdopen(fd, "rb")
        return self.file

    def __exit__(self, *exc):
        self.file.close()


@dataclass
class Bundle:
    root: Path  # real path of the bundle folder; nothing outside it is opened
    scene: Path  # the scene file inside root
    kind: str  # glb, gltf, usda, usdc
    limits: IngestLimits

    def resolve(self, reference: str, referrer: Path) -> Path:
        """The file inside the bundle that `reference` (relative to `referrer`) names.

        Refuses schemes (file:, http:, C:), absolute paths, escapes out of the root, and paths
        through symbolic links; never opens or stats the target outside the bundle.
        """
        where = _relative_name(referrer, self.root)
        if not reference:
            raise UnsafeReference(reference, "it is empty", where)
        if _SCHEME.match(reference):
            raise UnsafeReference(reference, "URI schemes are not allowed", where)
        if reference.startswith(("/", "\\")) or "\\" in reference or "\x00" in reference:
            raise UnsafeReference(reference, "absolute or non-POSIX paths are not allowed", where)
        candidate = Path(os.path.normpath(referrer.parent / reference))
        if candidate != self.root and self.root not in candidate.parents:
            raise UnsafeReference(reference, "it leads outside the bundle", where)
        # No component from the root down may be a symlink (lstat does not follow it).
        probe = self.root
        for part in candidate.relative_to(self.root).parts:
            probe = probe / part
            try:
                mode = os.lstat(probe).st_mode
            except FileNotFoundError:
                break
            if stat.S_ISLNK(mode):
                raise UnsafeReference(reference, "it passes through a symbolic link", where)
        return candidate

    def read_bytes(self, path: Path, what: str, limit: int | None = None) -> bytes:
        """Read a file already resolved inside the bundle, checking its size before reading."""
        limit = self.limits.max_bundle_bytes if limit is None else limit
        if not path.exists():
            raise MissingReference(
                f"{what}: {_relative_name(path, self.root)} is not in the bundle; add it to the "
                ".zip next to the scene file")
        if path.is_dir():
            raise MissingReference(f"{what}: {_relative_name(path, self.root)!r} is a folder of "
                                   "the bundle, not a file; reference the file by its name")
        with open_confined_fd(path) as f:
            size = os.fstat(f.fileno()).st_size
            if size > limit:
                raise LimitExceeded(f"{what} ({_relative_name(path, self.root)}) size", size, limit)
            # size + 1, not limit + 1: read(n) allocates n bytes first (2 GiB for any file).
            data = f.read(size + 1)
            if len(data) > limit:  # it grew since fstat
                raise LimitExceeded(f"{what} ({_relative_name(path, self.root)}) size",
                                    len(data), limit)
            return data


def open_bundle(path: str | os.PathLike, workdir: Path, limits: IngestLimits,
                root: str | os.PathLike | None = None) -> Bundle:
    """Check the bundle at `path` and, for a .zip or .usdz, extract it (capped) into `workdir`.

    A single scene file's bundle root is its folder, or `root` (a folder holding it) for local
    assets that reference siblings of their folder.
    """
    path = Path(path).absolute()
    if os.path.islink(path):
        raise UnsafeReference(path.name, "the bundle itself is a symbolic link")
    if not path.is_file():
        raise MissingReference(f"{path}: no such file")
    kind = sniff(path)
    size = path.stat().st_size
    if size > limits.max_bundle_bytes:
        raise LimitExceeded("bundle size", size, limits.max_bundle_bytes)
    if kind == "pack":
        raise UnsupportedFormat(f"{path.name} is already a scene pack; open it with open_pack")
    if kind not in ("zip", "usdz"):
        real_root = Path(os.path.realpath(root if root is not None else path.parent))
        scene = Path(os.path.realpath(path.parent)) / path.name
        if real_root not in scene.parents:
            raise UnsafeReference(str(path), f"it is not inside the bundle root {real_root}")
        return Bundle(root=real_root, scene=scene, kind=kind, limits=limits)
    root = Path(os.path.realpath(workdir)) / "bundle"
    root.mkdir(parents=True, exist_ok=False)
    names = extract_zip(path, root, limits)
    scene = _pick_scene(names, path, kind)
    return Bundle(root=root, scene=root / scene, kind=sniff(root / scene), limits=limits)


# Bytes of a zip's central directory allowed per entry the limits allow: a 46-byte header, a
# name, extra fields. The directory is refused by this size before zipfile parses it, which
# costs about 330 bytes of memory per entry: a 512 MiB upload of empty entries would take
# 3.5 GiB before the entry count could be checked.
_DIRECTORY_BYTES_PER_ENTRY = 1024


def _central_directory_size(path: Path) -> int:
    """The central directory size zipfile will read for the zip at `path`: the one its own end
    record reader finds (zipfile._EndRecData: the end record, or the zip64 record before its
    locator, which zipfile prefers whatever the end record says). A private function, used so
    that the size checked is exactly the size parsed."""
    with open(path, "rb") as f:
        end = zipfile._EndRecData(f)
    if end is None:
        raise zipfile.BadZipFile("no end of central directory record")
    return int(end[zipfile._ECD_SIZE])


def open_checked_zip(path: Path, limits: IngestLimits, shown_as: str | None = None) -> zipfile.ZipFile:
    """The zip at `path`, open, once its directory passed every check that needs no inflating:
    directory size and entry count, declared total size and its ratio to the archive's, names
    (relative, inside the archive, one entry per path), no links, no encryption. `shown_as`
    names the file in messages. The caller closes it."""
    shown = shown_as or path.name
    try:
        directory = _central_directory_size(path)
        if directory > limits.max_zip_entries * _DIRECTORY_BYTES_PER_ENTRY:
            raise LimitExceeded(f"{shown}: zip directory bytes", directory,
                                limits.max_zip_entries * _DIRECTORY_BYTES_PER_ENTRY,
                                f"at most {limits.max_zip_entries:,} entries are allowed")
        archive = zipfile.ZipFile(path)
    except (zipfile.BadZipFile, zipfile.LargeZipFile, UnicodeDecodeError, ValueError,
            NotImplementedError, EOFError) as exc:
        # (A name flagged UTF-8 that is not, a corrupt directory, an unknown feature.)
        raise MalformedFile(f"{shown}: not a readable zip archive ({exc})") from exc
    try:
        _check_directory(archive.infolist(), limits, shown, os.path.getsize(path))
    except BaseException:
        archive.close()
        raise
    return archive


# Below this uncompressed total an archive's overall ratio is not checked: a small archive of
# very compressible text is no threat to the disk, as entries up to _CHUNK are not either.
_RATIO_FREE_TOTAL = 16 << 20


def _check_directory(infos: list[zipfile.ZipInfo], limits: IngestLimits, shown: str,
                     archive_bytes: int) -> None:
    if len(infos) > limits.max_zip_entries:
        raise LimitExceeded(f"{shown}: zip entry count", len(infos), limits.max_zip_entries)
    # The total is capped like a single-file bundle (an extracted archive is never larger than
    # the largest file we would take whole), and its ratio like an entry's: many entries each
    # under the per-entry check's floor (2,000 x 1 MiB of zeros) are one bomb together. The
    # archive's size on disk is the denominator, as declared compressed sizes can lie.
    total = sum(i.file_size for i in infos)
    if total > limits.max_bundle_bytes:
        raise LimitExceeded(f"{shown}: uncompressed size", total, limits.max_bundle_bytes)
    ratio = total / max(archive_bytes, 1)
    if total > _RATIO_FREE_TOTAL and ratio > limits.max_zip_ratio:
        raise LimitExceeded(f"{shown}: compression ratio of the whole archive", round(ratio, 1),
                            limits.max_zip_ratio, "this looks like a zip bomb")
    files: set[str] = set()
    folders: set[str] = set()
    for info in infos:
        name = info.filename
        if info.flag_bits & 0x1:
            raise UnsafeReference(name, "encrypted zip entries are not supported", shown)
        if stat.S_ISLNK(info.external_attr >> 16):
            raise UnsafeReference(name, "zip entries may not be symbolic links", shown)
        if (name.startswith(("/", "\\")) or "\\" in name or _SCHEME.match(name)
                or ".." in Path(name).parts or "\x00" in name):
            raise UnsafeReference(name, "zip entry names must be relative paths inside the "
                                  "archive", shown)
        if info.is_dir():
            continue
        # Two entries extracting to one path (a name twice, "./a" and "a", a file "a" and a
        # file "a/b") would make one silently replace or block the other.
        path = os.path.normpath(name)
        if path == ".":
            raise MalformedFile(f"{shown}: zip entry {name!r} names no file; re-create the archive")
        if path in files:
            raise MalformedFile(f"{shown}: {path!r} is in the archive twice; keep one copy")
        parents = {str(p) for p in Path(path).parents if str(p) != "."}
        if path in folders or files & parents:
            clash = path if path in folders else min(files & parents)
            raise MalformedFile(f"{shown}: {clash!r} is both a file and a folder in the "
                                "archive; rename one of them")
        files.add(path)
        folders |= parents


def extract_zip(path: Path, dest: Path, limits: IngestLimits) -> list[str]:
    """Extract every regular file of the zip at `path` into `dest`, refusing anything unsafe.

    The directory is checked before any byte is inflated (open_checked_zip); inflation then stops
    as soon as an entry outgrows its declared size (a lying header cannot bomb us).
    """
    with open_checked_zip(path, limits) as archive:
        names = []
        for info in archive.infolist():
            name = info.filename
            if info.is_dir():
                continue
            ratio = info.file_size / max(info.compress_size, 1)
            if info.file_size > _CHUNK and ratio > limits.max_zip_ratio:
                raise LimitExceeded(f"{path.name}: compression ratio of {name}", round(ratio, 1),
                                    limits.max_zip_ratio, "this looks like a zip bomb")
            target = dest / name
            target.parent.mkdir(parents=True, exist_ok=True)
            written = 0
            with archive.open(info) as src, open(target, "xb") as out:
                while chunk := src.read(_CHUNK):
                    written += len(chunk)
                    if written > info.file_size:
                        raise MalformedFile(f"{path.name}: {name} inflates past its declared "
                                            "size; the archive is corrupt or hostile")
                    out.write(chunk)
            names.append(name)
        return names


_SCENE_SUFFIXES = (".glb", ".gltf", ".usd", ".usda", ".usdc")


def top_scene_files(names: list[str]) -> list[str]:
    """A zip's scene files nearest its top: the candidates for its root. When there are several,
    the archive's own name picks one (_pick_scene), so the same bytes are two scenes under two
    names (api/app/uploads.py keys them apart)."""
    scenes = [n for n in names if Path(n).suffix.lower() in _SCENE_SUFFIXES]
    if not scenes:
        return []
    depth = min(len(Path(n).parts) for n in scenes)
    return [n for n in scenes if len(Path(n).parts) == depth]


def _pick_scene(names: list[str], archive: Path, kind: str) -> str:
    scenes = [n for n in names if Path(n).suffix.lower() in _SCENE_SUFFIXES]
    if not scenes:
        raise MalformedFile(f"{archive.name}: no .glb, .gltf or .usd* file inside")
    if kind == "usdz":  # the package's first file is its root layer (usdz spec)
        if names[0] not in scenes:
            raise MalformedFile(f"{archive.name}: its first file {names[0]!r} is not a USD layer")
        return names[0]
    top = top_scene_files(scenes)
    if len(top) > 1:
        same_stem = [n for n in top if Path(n).stem == archive.stem]
        if len(same_stem) == 1:
            return same_stem[0]
        raise MalformedFile(
            f"{archive.name}: several scene files at its top level ({', '.join(sorted(top))}); "
            "keep one there (or name it like the archive) and move the others into folders")
    return top[0]


def _relative_name(path: Path, root: Path) -> str:
    try:
        return str(Path(path).relative_to(root))
    except ValueError:
        return Path(path).name
