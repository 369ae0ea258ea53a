"""Tiling builds its coverage-mask and filter tables once per process (about 0.2 s). A farm task
runs in a work horse forked for it, and the local renderer in a forked pool: built in the parent
first (renderer.render.prepare_process), the tables are inherited, and no frame rendered in a
child builds one. Each check runs in a fresh interpreter, where nothing is built yet."""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def run(script: str) -> None:
    done = subprocess.run([sys.executable, "-c", textwrap.dedent(script)], check=False, cwd=ROOT,
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stdout + done.stderr


def test_a_child_forked_after_prepare_process_renders_every_tiling_mode_without_building_a_table():
    run("""
        import os
        import numpy as np
        from renderer import _core
        from renderer.camera import Camera
        from renderer.render import RenderOptions, prepare_process, render_window
        from renderer.scene import single_mesh_scene

        pos = np.array([[-1, -1, 0], [1, -1, 0], [0, 1, 0]], np.float32)
        core = single_mesh_scene(pos, np.array([[0, 1, 2]], np.uint32)).to_core()
        cam = Camera.look_at((0, 0, 3), (0, 0, 0), width=64, height=64)
        assert _core.tables_built() == 0
        prepare_process(core, "tiling")
        built = _core.tables_built()
        assert built > 0
        pid = os.fork()
        if pid == 0:
            for samples, filt in ((64, "box"), (64, "cosine"), (1, "box")):
                r = render_window(core, cam, (0, 0, 64, 64),
                                  RenderOptions(algorithm="tiling", samples=samples, filter=filt))
                assert r.rgba[..., 3].sum() > 0
            os._exit(0 if _core.tables_built() == built else 3)
        _, status = os.waitpid(pid, 0)
        assert os.waitstatus_to_exitcode(status) == 0, "the child built a table of its own"
    """)


def test_the_local_renderers_pool_inherits_the_tables(tmp_path):
    run(f"""
        from renderer import _core
        import worker.local as local
        from worker.spec import JobSpec

        plain = local.render_window_frames

        def checked(*args, **kwargs):  # runs in the pool's forked processes
            before = _core.tables_built()
            assert before > 0, "the pool's process has no tables"
            yield from plain(*args, **kwargs)
            assert _core.tables_built() == before, "a frame built a table"

        local.render_window_frames = checked
        spec = JobSpec(scene="office:1", frames=(0, 1), width=64, height=64, window=32,
                       algorithm="tiling", samples=64)
        local.render_local(spec, {str(tmp_path / "out")!r}, progress=False, processes=2, report=False)
    """)


def test_only_a_rendering_process_keeps_freed_blocks():
    """keep_freed_blocks() (work horses, the local pool) keeps what a window frees for the next
    one; importing the core alone (the worker that forks the horses) leaves glibc's policy, so a
    long-lived process gives freed memory back. Measured by RSS after 200 MiB of 2 MiB arrays
    are allocated and freed."""
    script = """
        import numpy as np
        from renderer import _core
        from renderer.render import keep_freed_blocks

        def kept_after_free():
            rss = lambda: int(open("/proc/self/status").read().split("VmRSS:")[1].split()[0]) >> 10
            before = rss()
            arrays = [np.ones(1 << 18) for _ in range(100)]
            del arrays
            return rss() - before

        assert kept_after_free() < 50, "importing the core changed the heap policy"
        keep_freed_blocks()
        assert kept_after_free() > 150, "freed blocks were given back"
    """
    run(script)
