"""Scene ingestion: untrusted glTF / USD bundles into `Scene`s and scene packs.

    load_scene_file(path, **options) -> Scene      # .glb .gltf .usd* .zip (sandboxed) or .pack
    ingest_bundle(path, out_pack, **options) -> dict  # parse, build octrees, write the pack

Options: `fps` (glTF camera sampling), `time` (USD time code of the geometry), `root` (bundle
root folder for a single scene file, default its folder), `correct_layer_units` (USD), `sandbox`
(default True), and any `IngestLimits` field (`max_triangles=...`, `memory_bytes=...`).
"""

from __future__ import annotations

import os
import tempfile
import time as _time
from pathlib import Path
from typing import Any

from renderer.ingest.errors import IngestError, InvalidGeometry
from renderer.ingest.limits import IngestLimits
from renderer.pack import PACK_SUFFIXES
from renderer.scene import Scene

__all__ = ["IngestError", "IngestLimits", "ingest_bundle", "load_scene_file", "scene_summary"]

_OPTIONS = ("fps", "time", "root", "correct_layer_units")


def _split(kwargs: dict[str, Any]) -> tuple[IngestLimits, dict[str, Any], bool]:
    sandbox = bool(kwargs.pop("sandbox", True))
    options = {k: kwargs.pop(k) for k in _OPTIONS if k in kwargs}
    if options.get("root") is not None:
        options["root"] = str(options["root"])
    return IngestLimits(**kwargs), options, sandbox


def load_scene_file(path: str | os.PathLike, **kwargs: Any) -> Scene:
    """The scene in a bundle or pack file; refusals raise a subclass of `IngestError`."""
    path = Path(path)
    if path.suffix.lower() in PACK_SUFFIXES:
        from renderer.pack import open_pack

        scene, octrees = open_pack(path)
        scene.octrees = octrees if octrees is not None and len(octrees) else None
        return scene
    limits, options, sandbox = _split(kwargs)
    if sandbox:
        from renderer.ingest.sandbox import parse_in_sandbox

        return parse_in_sandbox(path, limits, options)
    from renderer.ingest.loaders import parse_bundle

    with tempfile.TemporaryDirectory(prefix="hiviz-ingest-") as work:
        return parse_bundle(path, Path(work), limits, **options)


def ingest_bundle(path: str | os.PathLike, out_pack: str | os.PathLike, *,
                  build_octrees: bool = True, **kwargs: Any) -> dict[str, Any]:
    """Parse a bundle (sandboxed), build the core's octrees once, and write the scene pack."""
    from renderer.pack import core_structures, write_pack

    t0 = _time.perf_counter()
    scene = load_scene_file(path, **kwargs)
    t1 = _time.perf_counter()
    blob, build_info = None, {}
    if build_octrees:
        try:
            core_scene = scene.to_core()
        except ValueError as exc:  # the core's own checks: still the input's fault, not ours
            raise InvalidGeometry(f"the scene was refused by the renderer: {exc}") from None
        blob = core_structures(core_scene)
        build_info = dict(getattr(core_scene, "build_info", {}) or {})
    t2 = _time.perf_counter()
    write_pack(scene, out_pack, octree_blob=blob, extra={"source": Path(path).name})
    summary = scene_summary(scene)
    summary.update(pack=str(out_pack), pack_bytes=os.path.getsize(out_pack),
                   octree_bytes=0 if blob is None else int(blob.nbytes), build_info=build_info,
                   parse_seconds=round(t1 - t0, 3), build_seconds=round(t2 - t1, 3))
    return summary


def camera_summary(cameras: dict[str, dict]) -> dict[str, dict]:
    """Each camera path's frames ([first, last], or None for a still camera), fps and key or
    camera count, by name (a scene summary's `cameras`)."""
    return {name: {"frames": path.get("frames"), "fps": path.get("fps"),
                   "count": len(path.get("cameras", path.get("keys", [])))}
            for name, path in cameras.items()}


def scene_summary(scene: Scene) -> dict[str, Any]:
    """What `hiviz inspect` shows: counts, bounds, cameras with frame ranges, warnings."""
    cameras = camera_summary(scene.cameras)
    return {
        "name": scene.name,
        "triangles": scene.triangle_count,
        "stored_triangles": sum(p.triangle_count for p in scene.prototypes),
        "prototypes": len(scene.prototypes),
        "instances": scene.instance_count,
        "materials": len(scene.material_colors),
        "bounds": scene.bounds().tolist(),
        "cameras": cameras,
        "warnings": list(scene.warnings),
    }
