"""Dispatch a bundle to its loader (runs inside the sandbox child; imports the heavy parsers)."""

from __future__ import annotations

import os
from pathlib import Path

from renderer.ingest.bundle import open_bundle
from renderer.ingest.errors import IngestError
from renderer.ingest.gltf import load_gltf
from renderer.ingest.limits import IngestLimits
from renderer.ingest.usd import load_usd
from renderer.scene import Scene


def parse_bundle(path: str | os.PathLike, workdir: Path, limits: IngestLimits, *,
                 fps: float = 24.0, time: float | None = None, root: str | None = None,
                 correct_layer_units: bool = False) -> Scene:
    bundle = open_bundle(path, workdir, limits, root=root)
    # USD's errors name layers by their absolute paths, in the server's private folder for an
    # extracted zip: the client knows them by their place in the bundle.
    prefix = str(bundle.root) + os.sep
    try:
        if bundle.kind in ("glb", "gltf"):
            scene = load_gltf(bundle, fps=fps)
        else:
            scene = load_usd(bundle, time=time, correct_layer_units=correct_layer_units)
    except IngestError as exc:
        exc.message = exc.message.replace(prefix, "")
        exc.args = (exc.message,)
        raise
    scene.warnings = [w.replace(prefix, "") for w in scene.warnings]
    return scene
