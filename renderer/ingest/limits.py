"""Caps on untrusted bundles, checked before anything is allocated.

Defaults fit a farm host: scenes up to tens of millions of rendered triangles; override any
field per call (`load_scene_file(path, max_triangles=...)`) or with `HIVIZ_INGEST_<FIELD>`.
"""

from __future__ import annotations

from pydantic import Field
from pydantic_settings import BaseSettings, SettingsConfigDict


class IngestLimits(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="HIVIZ_INGEST_", extra="forbid")

    max_bundle_bytes: int = Field(2 << 30, gt=0, description="bundle file, or zip uncompressed total")
    max_zip_entries: int = Field(10_000, gt=0)
    max_zip_ratio: float = Field(200.0, gt=1, description=(
        "expansion of the upload's bytes: uncompressed / compressed of a zip entry and of the "
        "whole zip, and a glTF's zero-filled accessors / the file's own bytes"))
    max_triangles: int = Field(200_000_000, gt=0, description="rendered (instances expanded)")
    max_prototype_triangles: int = Field(50_000_000, gt=0, description="stored (unique) triangles")
    max_instances: int = Field(10_000_000, gt=0)
    max_prototypes: int = Field(1_000_000, gt=0)
    max_node_depth: int = Field(256, gt=0, description="node / prim nesting")
    max_data_uri_bytes: int = Field(64 << 20, gt=0, description="decoded size of one data: URI")
    max_camera_frames: int = Field(100_000, gt=0)
    # RLIMIT_DATA (private writable memory), not address space, which counts what libraries
    # only reserve: a USD parse of 120 MiB resident maps 1.2 GiB. None: parser_memory_cap().
    memory_bytes: int | None = Field(None, gt=0, description=(
        "private memory cap of the parser child; default: 8 GiB, or what the container's "
        "memory limit leaves beside the worker"))
    time_seconds: float = Field(300.0, gt=0, description="wall-clock cap of the parser child")

    def parser_memory_cap(self, container_limit: int | None = None) -> int:
        """The parser child's cap. In a container (cgroup memory limit, e.g. 3 GiB in deploy/)
        it must leave room for the worker process, the forkserver and a waiting work horse, or
        the kernel kills the worker instead of the parse failing with a reason; on a host
        without one, 8 GiB (a 20M-triangle glTF of 360 MB needs 3 to 4 GiB, a 30M one loads)."""
        if self.memory_bytes is not None:
            return self.memory_bytes
        limit = container_limit if container_limit is not None else cgroup_memory_limit()
        cap = 8 << 30
        if limit is not None:
            cap = min(cap, max(512 << 20, limit - CONTAINER_ROOM))
        return cap


CONTAINER_ROOM = 1 << 30  # the worker process, the forkserver and a waiting work horse, with slack


def cgroup_memory_limit() -> int | None:
    """This process's cgroup memory limit in bytes (v2, then v1), or None when unlimited."""
    for path in ("/sys/fs/cgroup/memory.max", "/sys/fs/cgroup/memory/memory.limit_in_bytes"):
        try:
            with open(path) as f:
                text = f.read().strip()
        except OSError:
            continue
        if text.isdigit() and int(text) < (1 << 60):  # v1 says "unlimited" with a huge number
            return int(text)
        return None
    return None
