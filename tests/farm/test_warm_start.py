"""A worker loads a job's scene before forking the task's work horse, so horses inherit it; for a
tiling job it also builds tiling's tables there (about 0.2 s that every task's horse otherwise
paid on its first frame). Run in a fresh interpreter, where nothing is built yet, against the
real Redis holding the job."""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

from worker.spec import JobSpec

ROOT = Path(__file__).resolve().parents[2]


def test_the_worker_builds_tiling_tables_before_it_forks_a_horse(harness):
    farm = harness.farm()
    job_id = farm.submit(JobSpec(scene="office:1", frames=(0, 1), width=64, height=64, window=32,
                                 algorithm="tiling", samples=64))
    script = textwrap.dedent(f"""
        import redis
        from renderer import _core
        from worker.dispatch import ALL_QUEUES
        from worker.workerproc import FarmWorker

        worker = FarmWorker(list(ALL_QUEUES), connection=redis.Redis.from_url({harness.redis_url!r}))
        assert _core.tables_built() == 0
        worker._warm_scene({job_id!r})
        assert _core.tables_built() > 0, "no table built before the fork"
    """)
    done = subprocess.run([sys.executable, "-c", script], check=False, cwd=ROOT, env=harness.env,
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stdout + done.stderr
