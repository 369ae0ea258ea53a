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
    # The parser child runs in the worker's container (3 GiB limit in deploy/, beside the worker
    # process, the forkserver and the waiting work horse, about 0.3 GiB together): its cap must
    # leave them room, or the kernel kills the worker instead of the parse failing with a reason.
    # RLIMIT_DATA (private writable memory), not address space, which counts what libraries
    # only reserve: a USD parse of 120 MiB resident maps 1.2 GiB.
    memory_bytes: int = Field(2 << 30, gt=0, description="private memory cap of the parser child")
    time_seconds: float = Field(300.0, gt=0, description="wall-clock cap of the parser child")
