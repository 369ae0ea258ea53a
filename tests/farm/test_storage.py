"""Storage writes are atomic; results are write-once so a late duplicate changes nothing."""

from __future__ import annotations

import zipfile

import numpy as np
import pytest

from worker.storage import JobStore, Storage


def test_write_once_keeps_the_first_result(tmp_path):
    store = JobStore.at(tmp_path.as_uri())
    first = {"rgba": np.ones((2, 2, 4), np.float32)}
    late = {"rgba": np.zeros((2, 2, 4), np.float32)}
    assert store.write_part(3, "w0001", first, {"worker": "a"})
    assert not store.write_part(3, "w0001", late, {"worker": "b"})
    arrays, meta = store.read_part(3, "w0001")
    assert meta["worker"] == "a" and (arrays["rgba"] == 1).all()
    assert store.parts_done(3) == {"w0001"}
    # No temporary files are left behind, and nothing half-written is visible.
    assert [p.name for p in (tmp_path / "parts" / "0003").iterdir()] == ["w0001.part"]


def test_plain_writes_replace_and_archive_skips_parts(tmp_path):
    storage = Storage(str(tmp_path))
    storage.write_json("job.json", {"state": "running"})
    storage.write_json("job.json", {"state": "finished"})
    assert storage.read_json("job.json") == {"state": "finished"}
    store = JobStore(storage)
    store.write_part(0, "w0000", {"z": np.zeros((1, 1), np.float32)}, {})
    storage.write_bytes("frames/0000.png", b"png")
    # What an assembly's horse killed mid-write leaves (found by the reliability helper).
    (tmp_path / ".staging" / "tmpk1lled" / "frames").mkdir(parents=True)
    (tmp_path / ".staging" / "tmpk1lled" / "frames" / ".0000.1234.tmp.exr").write_bytes(b"half")
    store.write_archive()
    names = zipfile.ZipFile(tmp_path / "archive.zip").namelist()
    assert sorted(names) == ["frames/0000.png", "job.json"]
    assert not (tmp_path / ".staging").exists()  # the job's last result: its scratch goes


def test_a_failed_write_leaves_no_temporary_file(tmp_path):
    # A write that fails (a full disk, found by the reliability helper; here the name is taken
    # by a folder) left its .tmp- file in the job's folder for good.
    storage = Storage(tmp_path.as_uri())
    (tmp_path / "jobs" / "j" / "job.json").mkdir(parents=True)
    src = tmp_path / "src.bin"
    src.write_bytes(b"x")
    for write in (lambda: storage.write_bytes("jobs/j/job.json", b"{}"),
                  lambda: storage.put_file(src, "jobs/j/job.json")):
        with pytest.raises(OSError):
            write()
        assert not [p.name for p in (tmp_path / "jobs" / "j").iterdir() if p.name.startswith(".tmp-")]


def test_concurrent_stagings_on_one_local_store(tmp_path):
    """One staging's end removed the empty .staging folder between another's mkdir and its
    mkdtemp (FileNotFoundError): two render processes writing frames into one OUT/ hit it."""
    import threading

    from worker.storage import Storage

    storage = Storage(tmp_path.as_uri())
    errors = []

    def stage(n: int) -> None:
        try:
            for _ in range(n):
                with storage.staging_dir() as tmp:
                    (tmp / "x").write_bytes(b"1")
        except Exception as exc:  # noqa: BLE001 (collected for the assertion)
            errors.append(exc)

    threads = [threading.Thread(target=stage, args=(400,)) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors, errors[:1]


def test_a_staging_folder_name_taken_by_a_file_is_an_error_not_a_hang(tmp_path):
    import pytest

    from worker.storage import Storage

    (tmp_path / ".staging").write_text("not a folder")
    with pytest.raises(FileExistsError), Storage(tmp_path.as_uri()).staging_dir():
        pass


KILLED_ARCHIVE = """
import os, signal, sys
from worker.storage import JobStore
store = JobStore.at(sys.argv[1])
real = store.storage.read_bytes
def dying(rel):
    if rel == "frames/0001.exr":
        os.kill(os.getpid(), signal.SIGKILL)  # a finish task's horse OOM-killed mid-archive
    return real(rel)
store.storage.read_bytes = dying
store.write_archive()
"""


def test_an_archive_write_killed_mid_way_leaves_nothing_once_the_job_ends(tmp_path):
    """A killed archive write left its temporary file, as big as the job's results, in the job
    folder for good (found by the review helper). It is written in .staging, which the job's
    end sweeps."""
    import signal
    import subprocess
    import sys
    from pathlib import Path

    storage = Storage(str(tmp_path))
    for i in range(3):
        storage.write_bytes(f"frames/{i:04d}.exr", bytes(200_000))
    root = Path(__file__).resolve().parents[2]
    killed = subprocess.run([sys.executable, "-c", KILLED_ARCHIVE, str(tmp_path)], check=False, cwd=root)
    assert killed.returncode == -signal.SIGKILL
    assert [p for p in tmp_path.rglob("*") if ".tmp-" in p.name]  # what the killed write left
    JobStore(storage).write_archive()  # the finish task, retried
    assert sorted(zipfile.ZipFile(tmp_path / "archive.zip").namelist()) == [f"frames/{i:04d}.exr" for i in range(3)]
    assert not [p for p in tmp_path.rglob("*") if ".tmp-" in p.name or ".staging" in p.parts]
