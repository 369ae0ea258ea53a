"""From a job's `scene` string to a compiled scene, cached per host and per worker process.

A scene is a built-in spec (`office:6`, built by `renderer.scenes`) or a scene pack: a path, a
URL, or a name relative to the farm's storage (`scenes/<id>.hvpack`). A pack is fetched once per
host into the cache folder (temporary name, then rename, under a file lock) and memory-mapped
by every task on that host. Within a worker the compiled scene is kept in a small cache in the
*parent* process, so the work horses forked for each task inherit it without loading anything.
"""

from __future__ import annotations

import fcntl
import hashlib
import os
import threading
import time
import uuid
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from renderer.pack import PACK_SUFFIXES
from worker.storage import Storage

BUILTIN_SCHEMES = ("file://", "s3://", "memory://", "gs://", "http://", "https://")


def is_builtin(scene: str) -> bool:
    """Whatever `renderer.scenes.load_scene_spec` reads (`office:6`, a local .npz or scene file);
    scene packs and URLs go through storage and the host's cache instead."""
    return not scene.startswith(BUILTIN_SCHEMES) and not scene.endswith(PACK_SUFFIXES)


@dataclass
class LoadedScene:
    scene: Any  # renderer.scene.Scene
    core: Any  # the compiled scene
    ref: str
    pack: Path | None = None  # the host cache's file it maps, if any


class SceneCache:
    """Compiled scenes by reference, most recent last; at most `capacity` kept."""

    def __init__(self, capacity: int = 2):
        self.capacity = capacity
        self._items: OrderedDict[str, LoadedScene] = OrderedDict()
        self._lock = threading.Lock()

    def get(self, ref: str, storage: Storage | None, cache_dir: str | os.PathLike) -> LoadedScene:
        with self._lock:
            if ref in self._items:
                self._items.move_to_end(ref)
                loaded = self._items[ref]
                if loaded.pack is not None:
                    _mark_used(loaded.pack)  # in use here: not to be evicted from the host cache
                return loaded
        loaded = load_scene(ref, storage, cache_dir)
        with self._lock:
            self._items[ref] = loaded
            while len(self._items) > self.capacity:
                self._items.popitem(last=False)
        return loaded


SCENES = SceneCache()


def load_scene(ref: str, storage: Storage | None, cache_dir: str | os.PathLike) -> LoadedScene:
    from renderer.pack import open_pack

    if is_builtin(ref):
        local = builtin_pack(ref, cache_dir)
        if local is None:  # a file of the user's: read it where it is
            from renderer.scenes import load_scene_spec

            scene = load_scene_spec(ref)
            return LoadedScene(scene, scene.to_core(), ref)
    else:
        local = fetch_pack(ref, storage, cache_dir)
    scene, octrees = open_pack(local)
    cached = local if local.parent == Path(cache_dir) / "packs" else None  # not a user's own file
    return LoadedScene(scene, scene.to_core(octrees=octrees), ref, cached)


def builtin_pack(ref: str, cache_dir: str | os.PathLike) -> Path | None:
    """A procedural scene (`office:6`) as a pack in the host's cache, built by the first worker
    that needs it: the others map it instead of generating the geometry and octrees again.
    Keyed by the generator's source and the core's structure recipe, so a changed generator or
    core never serves a stale pack."""
    import renderer.scenes
    from renderer import _core
    from renderer.pack import PACK_FORMAT_VERSION, core_structures, write_pack
    from renderer.scenes import is_procedural, load_scene_spec

    if not is_procedural(ref):
        return None
    sources = sorted(Path(renderer.scenes.__file__).parent.glob("*.py"))
    # The core's tiling-structure recipe too: a pack from an older recipe is rebuilt here, once,
    # instead of its tiling section being dropped and rebuilt in every worker process.
    digest = hashlib.sha256(f"{ref}|{PACK_FORMAT_VERSION}|{_core.TILING_STRUCTURES_VERSION}".encode())
    for path in sources:
        digest.update(path.read_bytes())

    def build(tmp: Path) -> None:
        scene = load_scene_spec(ref)
        write_pack(scene, tmp, core_structures(scene.to_core()))

    return _cached_pack(cache_dir, f"builtin-{digest.hexdigest()[:32]}", build)


def fetch_pack(ref: str, storage: Storage | None, cache_dir: str | os.PathLike) -> Path:
    """The pack as a local file: as is when local, else copied once into the host's cache."""
    if ref.startswith("file://"):
        return Path(ref[len("file://"):])
    if not ref.startswith(BUILTIN_SCHEMES):
        if os.path.exists(ref):
            return Path(ref)
        if storage is None:
            raise FileNotFoundError(f"scene pack {ref!r} not found")
        if storage.local:
            return Path(storage.path(ref))
        source, rel = storage, ref
    else:
        source, rel = Storage(ref.rsplit("/", 1)[0], None), ref.rsplit("/", 1)[1]
    digest = hashlib.sha256(f"{source.url}|{source.path(rel)}".encode()).hexdigest()[:32]
    return _cached_pack(cache_dir, digest, lambda tmp: source.get_file(rel, tmp))


def _cached_pack(cache_dir: str | os.PathLike, name: str, make) -> Path:
    """`cache_dir/packs/NAME.hvpack`, made by `make(tmp)` once per host however many workers ask
    (a file lock), and published whole by a rename."""
    cache = Path(cache_dir) / "packs"
    cache.mkdir(parents=True, exist_ok=True)
    target = cache / f"{name}.hvpack"
    if target.exists():
        _mark_used(target)
        if target.exists():  # (not evicted between the two: else fetched again below)
            return target
    with open(cache / f"{name}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not target.exists():
            tmp = cache / f".{name}.{uuid.uuid4().hex}.hvpack"
            try:
                make(tmp)
                os.replace(tmp, target)
            finally:
                tmp.unlink(missing_ok=True)
            evict_packs(cache, keep=target)
    return target


# A pack used this recently is never evicted: a worker of the host may be about to open it.
EVICT_IDLE_S = 600


def _mark_used(pack: Path) -> None:
    """A pack's mtime is its last use (eviction deletes the least recently used first)."""
    try:
        os.utime(pack)
    except OSError:  # a read-only cache: eviction is then not ours to do either
        pass


def evict_packs(cache: Path, keep: Path, limit: int | None = None) -> list[Path]:
    """Keep the host's pack cache under `limit` bytes (HIVIZ_CACHE_MAX_BYTES): delete the packs
    used least recently, never `keep` nor one used in the last EVICT_IDLE_S seconds (the cache
    then stays over its limit until they go idle; a worker marks the pack of every task it
    runs). A process that still maps a deleted pack keeps reading it: the file lives until it
    is unmapped (its blocks with it). Returns the packs deleted."""
    if limit is None:
        from worker.settings import get_settings

        limit = get_settings().cache_max_bytes
    if not limit:
        return []
    packs = []
    for path in cache.glob("*.hvpack"):
        if path.name.startswith("."):  # one being written
            continue
        try:
            st = path.stat()
        except FileNotFoundError:  # evicted by another worker meanwhile
            continue
        packs.append((st.st_mtime, st.st_size, path))
    total = sum(size for _, size, _ in packs)
    deleted, now = [], time.time()
    for _, size, path in sorted(packs):
        if total <= limit:
            break
        try:  # as of now: a worker may have marked it used since the listing
            idle = now - path.stat().st_mtime >= EVICT_IDLE_S
        except FileNotFoundError:
            idle = False
        if path == keep or not idle:
            continue
        path.unlink(missing_ok=True)
        total -= size
        deleted.append(path)
    return deleted
