"""The farm on s3:// storage (a moto server on loopback): scene pack fetched into the host cache,
results written through fsspec, downloaded by the client, equal to a local render."""

from __future__ import annotations

import json
import subprocess
import sys
import time
import urllib.error
import urllib.request
from pathlib import Path

import boto3
import numpy as np
import pytest

from renderer.pack import write_pack
from renderer.scenes import load_scene_spec
from tests.farm.helpers import assert_same_frames, reference, wait_job
from worker.client import download
from worker.redis_server import free_port
from worker.spec import JobSpec
from worker.storage import JobStore, Storage


@pytest.fixture
def s3(tmp_path):
    port = free_port()
    proc = subprocess.Popen([sys.executable, "-m", "moto.server", "-H", "127.0.0.1", "-p", str(port)],
                            stdout=open(tmp_path / "moto.log", "w"),  # noqa: SIM115
                            stderr=subprocess.STDOUT)
    endpoint = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + 30
    while True:
        try:
            urllib.request.urlopen(endpoint, timeout=1).close()
            break
        except (urllib.error.URLError, ConnectionError):
            if time.monotonic() > deadline or proc.poll() is not None:
                raise RuntimeError((tmp_path / "moto.log").read_text())
            time.sleep(0.1)
    creds = {"aws_access_key_id": "testing", "aws_secret_access_key": "testing", "region_name": "us-east-1"}
    boto3.client("s3", endpoint_url=endpoint, **creds).create_bucket(Bucket="farm")
    options = {"endpoint_url": endpoint, "key": "testing", "secret": "testing"}
    yield "s3://farm/hiviz", options
    proc.terminate()
    proc.wait(10)


def test_write_once_on_s3(s3):
    url, options = s3
    store = JobStore.at(url, options)
    assert store.write_part(0, "w0000", {"z": np.ones((2, 2), np.float32)}, {"worker": "a"})
    assert not store.write_part(0, "w0000", {"z": np.zeros((2, 2), np.float32)}, {"worker": "b"})
    assert store.read_part(0, "w0000")[1]["worker"] == "a"
    assert store.parts_done(0) == {"w0000"}
    assert not [p for p in store.storage.list() if ".tmp-" in p]


def test_job_on_s3_storage_equals_local_render(s3, harness, tmp_path):
    url, options = s3
    scene = load_scene_spec("office:1")
    pack = write_pack(scene, tmp_path / "office1.hvpack", scene.to_core().octree_blob())
    Storage(url, options).put_file(pack, "scenes/office1.hvpack")
    harness.env.update({"HIVIZ_STORAGE_URL": url, "HIVIZ_STORAGE_OPTIONS": json.dumps(options)})
    harness.start_worker()
    harness.wait_workers_alive()
    farm = harness.farm(storage_url=url, storage_options=options)
    spec = JobSpec(scene="scenes/office1.hvpack", frames=(0, 3), width=64, height=64, window=32, chunk=2)
    job_id = farm.submit(spec)
    assert wait_job(farm.state, job_id, 90, harness) == "finished"
    out = tmp_path / "out"
    download(farm, job_id, out)
    assert (out / "archive.zip").exists() and (out / "windows.json").exists()
    assert_same_frames(out, reference(spec.model_copy(update={"scene": str(pack)}), tmp_path), range(4))
    cache = Path(harness.env["HIVIZ_CACHE_DIR"]) / "packs"
    assert [p for p in cache.glob("*.hvpack") if not p.name.startswith("builtin-")]  # fetched once


def test_an_archive_on_s3_is_written_with_no_local_copy_and_whole_or_not_at_all(s3, monkeypatch):
    """On an object store the archive was built in the worker's temporary folder, then
    uploaded: a long shot's archive (about 6 MB a 1080p frame) outgrew the worker's scratch
    disk and the finish task failed (the pod evicted, on Kubernetes; found by the deployment
    helper). It is now streamed as a multipart upload, completed only when whole."""
    import io
    import tempfile
    import zipfile

    url, options = s3
    store = JobStore.at(url, options)
    members = {f"frames/{i:04d}.exr": np.random.default_rng(i).bytes(3 << 20) for i in range(4)}
    members["stats/0000.json"] = b'{"frame": 0}'
    for rel, data in members.items():
        store.storage.write_bytes(rel, data)
    monkeypatch.setattr(tempfile, "tempdir", "/nonexistent-scratch")  # no local scratch at all
    store.write_archive()
    with zipfile.ZipFile(io.BytesIO(store.storage.read_bytes("archive.zip"))) as zf:
        assert {n: zf.read(n) for n in zf.namelist()} == members
        # Sizes and CRC in each local header, no data descriptor after the member: a stream
        # reader (Java's ZipInputStream) refuses stored members with one.
        assert [i.filename for i in zf.infolist() if i.flag_bits & 0x08] == []
    # A write that fails part-way publishes nothing: the old archive stays as it was.
    before = store.storage.read_bytes("archive.zip")
    real_read = store.storage.read_bytes

    def failing_read(rel):
        if rel == "frames/0003.exr":
            raise OSError("storage went away")
        return real_read(rel)

    monkeypatch.setattr(store.storage, "read_bytes", failing_read)
    with pytest.raises(OSError, match="went away"):
        store.write_archive()
    monkeypatch.undo()
    assert store.storage.read_bytes("archive.zip") == before
