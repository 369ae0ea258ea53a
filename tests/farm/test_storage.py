"""Storage writes are atomic; results are write-once so a late duplicate changes nothing."""

from __future__ import annotations

import zipfile

import numpy as np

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
    store.write_archive()
    names = zipfile.ZipFile(tmp_path / "archive.zip").namelist()
    assert sorted(names) == ["frames/0000.png", "job.json"]
