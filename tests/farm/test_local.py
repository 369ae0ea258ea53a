"""`render_local`: the farm's planner and assembler over a local pool, equal to whole frames."""

from __future__ import annotations

import json

import numpy as np

from renderer.camera_path import camera_of
from renderer.outputs import FrameImages, write_outputs
from renderer.render import render_frame
from tests.farm.helpers import assert_same_frames
from worker.local import render_local
from worker.scenes import load_scene
from worker.spec import JobSpec
from worker.windows import camera_path_of, render_options


def test_cosine_hump_windows_with_apron_stitch_into_the_whole_frame(tmp_path):
    # Partial edge windows (96 x 80 in windows of 32) and a filter that reaches past each window.
    spec = JobSpec(scene="office:2", frames=(0, 1), width=96, height=80, window=32,
                   algorithm="tiling", samples=64, filter="cosine-hump")
    job = render_local(spec, tmp_path / "out", progress=False, processes=2)
    loaded = load_scene(spec.scene, None, tmp_path / "cache")
    path = camera_path_of(spec, loaded.scene)
    for f in spec.frame_list():
        whole = render_frame(loaded.core, camera_of(path, f, 96, 80), render_options(spec))
        write_outputs(tmp_path / "whole", f, FrameImages.of(whole), [])
    assert_same_frames(tmp_path / "out", tmp_path / "whole", spec.frame_list())
    windows = json.loads((tmp_path / "out" / "windows.json").read_text())["windows"]
    assert len(windows) == 2 * 9 and {tuple(w["rect"]) for w in windows if w["frame"] == 0} >= {
        (64, 64, 32, 16)}  # the bottom-right partial window
    assert job["timing"]["windows"] == 18 and (tmp_path / "out" / "report.html").exists()


def test_a_second_run_into_the_same_folder_replaces_the_first(tmp_path):
    first = JobSpec(scene="office:1", frames=(0, 2), width=64, height=64, window=32)
    render_local(first, tmp_path / "out", progress=False, processes=1, report=False)
    second = first.model_copy(update={"frames": (0, 0), "samples": 4})
    render_local(second, tmp_path / "out", progress=False, processes=1, report=False)
    assert sorted(p.name for p in (tmp_path / "out" / "frames").iterdir()) == ["0000.exr", "0000.png"]
    stats = json.loads((tmp_path / "out" / "stats" / "0000.json").read_text())
    assert stats["samples"] == 4


def test_a_builtin_pack_is_rebuilt_for_another_core_structure_recipe(tmp_path, monkeypatch):
    """A cached built-in pack is keyed by the core's tiling-structure recipe as well as the
    generator: a core that builds tiling's structures differently gets a pack of its own."""
    from renderer import _core
    from worker.scenes import builtin_pack

    first = builtin_pack("office:1", tmp_path)
    assert builtin_pack("office:1", tmp_path) == first  # cached
    monkeypatch.setattr(_core, "TILING_STRUCTURES_VERSION", _core.TILING_STRUCTURES_VERSION + 1, raising=True)
    other = builtin_pack("office:1", tmp_path)
    assert other != first and other.exists() and first.exists()


def test_the_hosts_pack_cache_stays_under_its_limit_without_deleting_packs_in_use(tmp_path, monkeypatch):
    """The pack cache never deleted anything: a long-lived worker fetching one pack per job
    filled its volume and was evicted (a 20 GiB emptyDir on Kubernetes; found by the deployment
    helper). Past HIVIZ_CACHE_MAX_BYTES the packs used least recently go, but none used in the
    last minutes (a worker may be opening it), and a mapped pack stays readable once deleted."""
    import os
    import time

    from renderer.pack import open_pack
    from worker.scenes import builtin_pack, fetch_pack
    from worker.settings import get_settings
    from worker.storage import Storage

    # An object store (fsspec's memory one): its packs are fetched into the cache, as from S3.
    storage = Storage(f"memory://cache-test-{tmp_path.name}", None)
    builtin_pack_path = builtin_pack("office:1", tmp_path / "build")
    size = builtin_pack_path.stat().st_size
    for name in ("a", "b", "c"):
        storage.put_file(builtin_pack_path, f"scenes/{name}.hvpack")
    monkeypatch.setenv("HIVIZ_CACHE_MAX_BYTES", str(int(2.5 * size)))
    get_settings.cache_clear()
    cache = tmp_path / "cache"
    try:
        a = fetch_pack("scenes/a.hvpack", storage, cache)
        mapped, _ = open_pack(a)  # a worker renders from it
        b = fetch_pack("scenes/b.hvpack", storage, cache)
        hour_ago = time.time() - 3600
        os.utime(a, (hour_ago, hour_ago))
        c = fetch_pack("scenes/c.hvpack", storage, cache)
        assert not a.exists() and b.exists() and c.exists()  # a: idle for an hour, the oldest
        assert np.isfinite(mapped.prototypes[0].positions).all()  # still readable through its mapping
        # Recently used packs stay, over the limit, until they go idle.
        d = fetch_pack("scenes/a.hvpack", storage, cache)
        assert b.exists() and c.exists() and d.exists()
        assert fetch_pack("scenes/b.hvpack", storage, cache) == b  # a hit marks it used
    finally:
        get_settings.cache_clear()


def test_a_pack_a_worker_keeps_rendering_from_is_kept_in_the_hosts_cache(tmp_path, monkeypatch):
    """Only a fetch marked a pack used: one a worker had rendered from for an hour, its scene
    held in the worker's own cache, was the first evicted when another scene came (found by the
    review helper). Every task's scene lookup marks it."""
    import os
    import time

    from worker.scenes import SceneCache, evict_packs
    from worker.storage import Storage

    storage = Storage(f"memory://keep-test-{tmp_path.name}", None)
    from worker.scenes import builtin_pack

    built = builtin_pack("office:1", tmp_path / "build")
    for name in ("hot", "cold"):
        storage.put_file(built, f"scenes/{name}.hvpack")
    cache_dir, scenes = tmp_path / "cache", SceneCache()
    hot = scenes.get("scenes/hot.hvpack", storage, cache_dir).pack
    cold = scenes.get("scenes/cold.hvpack", storage, cache_dir).pack
    hour_ago = time.time() - 3600
    for pack in (hot, cold):
        os.utime(pack, (hour_ago, hour_ago))
    scenes.get("scenes/hot.hvpack", storage, cache_dir)  # the next task of the hot scene's job
    assert evict_packs(cache_dir / "packs", keep=cache_dir / "packs" / "none", limit=hot.stat().st_size) == [cold]
    assert hot.exists()
