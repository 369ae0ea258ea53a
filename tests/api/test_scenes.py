"""Scene uploads: streamed, size-limited before reading past the limit, content-addressed,
refused with the reason when malformed or hostile, ingested by a real worker."""

from __future__ import annotations

import hashlib
import json
import socket
import time
from urllib.parse import urlparse

from rq import Queue

from tests.api import bundles
from tests.api.conftest import UPLOAD_LIMIT


def _read_answer(s: socket.socket) -> str:
    """One HTTP response off a raw socket: headers, then Content-Length bytes of body."""
    data = b""
    while b"\r\n\r\n" not in data:
        data += s.recv(65536)
    head, _, body = data.partition(b"\r\n\r\n")
    length = int(next(line.split(b":")[1] for line in head.split(b"\r\n")
                      if line.lower().startswith(b"content-length")))
    while len(body) < length:
        body += s.recv(65536)
    return (head + b"\r\n\r\n" + body).decode(errors="replace")


def _raw(client, data: bytes, filename: str, wait: float = 0):
    return client.post("/v1/scenes", content=data, params={"filename": filename, "wait": wait},
                       headers={"Content-Type": "application/octet-stream"})


def test_upload_ingests_once_and_reports_summary(tenant, workers):
    data = bundles.cube_glb(size=1.25)
    first = _raw(tenant, data, "cube.glb", wait=60)
    assert first.status_code == 201, first.text
    scene = first.json()
    assert scene["state"] == "ready"
    assert first.headers["location"] == f"/v1/scenes/{scene['id']}"
    assert scene["summary"]["triangles"] == 12 and scene["summary"]["instances"] == 1
    assert "Cam" in scene["summary"]["cameras"]
    # The same bytes again, as multipart this time: the same scene, nothing stored twice.
    again = tenant.post("/v1/scenes", files={"file": ("other-name.glb", data)})
    assert again.status_code == 200 and again.json()["id"] == scene["id"]
    listed = tenant.get("/v1/scenes").json()["scenes"]
    assert [s["id"] for s in listed] == [scene["id"]]
    assert tenant.get(f"/v1/scenes/{scene['id']}").json()["state"] == "ready"


def test_upload_without_wait_answers_at_once(tenant, workers):
    response = _raw(tenant, bundles.cube_glb(size=1.5), "later.glb")
    assert response.status_code == 202
    scene_id = response.json()["id"]
    deadline = time.monotonic() + 60
    while tenant.get(f"/v1/scenes/{scene_id}").json()["state"] == "ingesting":
        assert time.monotonic() < deadline, "ingest did not finish"
        time.sleep(0.2)
    assert tenant.get(f"/v1/scenes/{scene_id}").json()["state"] == "ready"


def test_declared_length_over_limit_is_refused_before_the_body(api, tenant):
    # Announce 1 GiB and send nothing: the answer must come without waiting for the body.
    host = urlparse(api.url)
    with socket.create_connection((host.hostname, host.port), timeout=10) as s:
        s.sendall(("POST /v1/scenes?filename=big.glb HTTP/1.1\r\nHost: x\r\n"
                   f"Authorization: Bearer {tenant.token}\r\n"
                   "Content-Type: application/octet-stream\r\n"
                   f"Content-Length: {1 << 30}\r\n\r\n").encode())
        answer = _read_answer(s)
    assert answer.startswith("HTTP/1.1 413"), answer
    assert "application/problem+json" in answer and "/problems/payload-too-large" in answer


def test_streamed_body_is_cut_at_the_limit(api, tenant):
    # Chunked, no length: the server must stop reading once past the limit and answer 413
    # while the body's end (which never comes) is still outstanding.
    host = urlparse(api.url)
    with socket.create_connection((host.hostname, host.port), timeout=15) as s:
        s.sendall(("POST /v1/scenes?filename=big.glb HTTP/1.1\r\nHost: x\r\n"
                   f"Authorization: Bearer {tenant.token}\r\n"
                   "Content-Type: application/octet-stream\r\n"
                   "Transfer-Encoding: chunked\r\n\r\n").encode())
        chunk = b"glTF" + b"\0" * (64 << 10)
        sent = 0
        while sent <= UPLOAD_LIMIT + len(chunk):
            s.sendall(f"{len(chunk):x}\r\n".encode() + chunk + b"\r\n")
            sent += len(chunk)
        answer = _read_answer(s)
    assert answer.startswith("HTTP/1.1 413"), answer
    assert f"{UPLOAD_LIMIT:,}" in answer


def test_over_limit_through_httpx(tenant):
    response = _raw(tenant, b"glTF" + b"\0" * (UPLOAD_LIMIT + 10), "big.glb")
    assert response.status_code == 413
    assert response.headers["content-type"].startswith("application/problem+json")
    assert response.json()["limit"] == UPLOAD_LIMIT


def test_refusals_at_upload_name_the_reason(tenant):
    cases = [
        (b"this is not a glb", "fake.glb", "magic_mismatch", "first bytes"),
        (bundles.cube_glb(), "scene.exe", "unsupported_format", "unsupported extension"),
        (b"HIVIZPK\0....", "sneaky.pack", "unsupported_format", "scene packs are made by ingest"),
        (bundles.zip_of({"../../evil.gltf": b"{}"}), "climb.zip", "unsafe_reference", "relative paths"),
        (bundles.zip_of({"a.gltf": b"{}"}, symlinks={"b.bin": "/etc/passwd"}), "link.zip",
         "unsafe_reference", "symbolic links"),
        (b"PK\x03\x04garbage", "broken.zip", "malformed", "not a readable zip"),
        (b"", "empty.glb", "malformed", "empty"),
    ]
    for data, name, code, words in cases:
        response = _raw(tenant, data, name)
        assert response.status_code == 422, (name, response.text)
        body = response.json()
        assert body["type"] == "/problems/scene-rejected" and body["code"] == code, (name, body)
        assert words in body["detail"], (name, body["detail"])
    assert tenant.get("/v1/scenes").json()["scenes"] == []


def test_hostile_bundles_fail_in_ingest_with_the_reason(tenant, workers):
    cases = [
        (bundles.escaping_gltf(), "escape.gltf", "unsafe_reference", "/etc/passwd"),
        (bundles.index_out_of_range_glb(), "badindex.glb", None, None),
        (b"{ not json", "bad.gltf", "malformed", None),
    ]
    for data, name, code, words in cases:
        response = _raw(tenant, data, name, wait=90)
        assert response.status_code == 422, (name, response.text)
        body = response.json()
        assert body["type"] == "/problems/scene-rejected", body
        if code:
            assert body["code"] == code, (name, body)
        if words:
            assert words in body["detail"], body
        scene = tenant.get(f"/v1/scenes/{body['scene']}").json()
        assert scene["state"] == "failed" and scene["reason"] == body["detail"]
        # A failed scene cannot be rendered, and the job says why.
        job = tenant.post("/v1/jobs", json={"scene": body["scene"], "frames": [0, 0]})
        assert job.status_code == 422 and job.json()["type"] == "/problems/scene-not-ready"
        assert body["detail"] in job.json()["detail"]


def test_a_multipart_upload_cut_off_before_its_closing_boundary_is_refused(tenant):
    """python-multipart's finalize() accepts a body that stops inside the file part: half a
    bundle was stored and ingested as if whole."""
    data = bundles.cube_glb(size=1.85)  # (a size no other test uploads: scenes are shared by hash)
    body = (b"--cut\r\nContent-Disposition: form-data; name=\"file\"; filename=\"cut.glb\"\r\n"
            b"Content-Type: application/octet-stream\r\n\r\n" + data[: len(data) // 2])
    response = tenant.post("/v1/scenes", content=body,
                           headers={"Content-Type": "multipart/form-data; boundary=cut"})
    assert response.status_code == 422, response.text
    assert "closing boundary" in response.json()["detail"]
    whole = body + data[len(data) // 2:] + b"\r\n--cut--\r\n"
    accepted = tenant.post("/v1/scenes", content=whole,
                           headers={"Content-Type": "multipart/form-data; boundary=cut"})
    assert accepted.status_code == 202, accepted.text
    assert [s["id"] for s in tenant.get("/v1/scenes").json()["scenes"]] == [accepted.json()["id"]]


def test_delete_scene(tenant, workers, storage_root, blob_of):
    scene = _raw(tenant, bundles.cube_glb(size=1.75), "gone.glb", wait=60).json()
    sha = blob_of(scene)
    assert (storage_root / "scenes" / f"{sha}.hvpack").exists()
    assert tenant.delete(f"/v1/scenes/{scene['id']}").status_code == 204
    assert tenant.get(f"/v1/scenes/{scene['id']}").status_code == 404
    assert not (storage_root / "scenes" / f"{sha}.hvpack").exists()
    assert tenant.delete(f"/v1/scenes/{scene['id']}").status_code == 404


def test_wrong_content_type(tenant):
    response = tenant.post("/v1/scenes?filename=a.glb", content=b"glTF",
                           headers={"Content-Type": "text/plain"})
    assert response.status_code == 415
    assert response.json()["type"] == "/problems/unsupported-media-type"


def test_a_multipart_body_in_chunks_of_any_size_is_read_whole(tmp_path):
    """The network may split a part's headers anywhere: a header name cut in two was lost (its
    halves overwrote each other) and the upload refused as having no `file` part."""
    import asyncio

    from api.app.uploads import _receive_multipart

    data = bundles.cube_glb(size=1.95)
    body = (b"--cut\r\nContent-Disposition: form-data; name=\"file\"; filename=\"c.glb\"\r\n"
            b"Content-Type: application/octet-stream\r\n\r\n" + data + b"\r\n--cut--\r\n")

    class Chunked:  # a request whose body arrives `step` bytes at a time
        def __init__(self, step):
            self.step = step

        async def stream(self):
            for i in range(0, len(body), self.step):
                yield body[i:i + self.step]

    for step in (1, 7, 64, len(body)):
        dest = tmp_path / str(step)
        dest.mkdir()
        upload = asyncio.run(_receive_multipart(Chunked(step), dest, 1 << 20, b"cut"))
        assert upload.filename == "c.glb" and upload.size == len(data), step
        assert upload.path.read_bytes() == data, step


def test_a_zip_with_several_top_level_scenes_takes_the_one_named_like_it(tenant, workers):
    """The zip rule (the top-level scene file named like the archive is the root) never held
    through the API, which stored every upload as `bundle.zip` (and named it so in messages)."""
    doc, blob = bundles.cube_document(size=1.5)
    doc["buffers"][0]["uri"] = "cube.bin"
    text = json.dumps(doc).encode()
    data = bundles.zip_of({"Shot.gltf": text, "Other.gltf": text, "cube.bin": blob})
    ready = _raw(tenant, data, "Shot.zip", wait=60).json()
    assert ready["state"] == "ready", ready
    other = _raw(tenant, bundles.zip_of({"A.gltf": text, "B.gltf": text, "cube.bin": blob}), "Take 2.zip", wait=60)
    assert other.status_code in (201, 422), other.text
    reason = other.json().get("reason") or other.json().get("detail")
    assert "several scene files" in reason and "Take" in reason and "bundle.zip" not in reason, reason


def test_warnings_name_files_inside_the_bundle_not_the_servers_folders(tenant, workers):
    layer = b'#usda 1.0\n(\n    defaultPrim = "World"\n)\ndef Xform "World"\n{\n'
    layer += b'    def "Ref" (\n        references = @./sub/missing.usda@</Nowhere>\n    )\n    {\n    }\n'
    layer += b'    def Mesh "tri"\n    {\n        int[] faceVertexCounts = [3]\n'
    layer += b'        int[] faceVertexIndices = [0, 1, 2]\n        point3f[] points = [(0, 0, 0), (1, 0, 0), (0, 1, 0)]\n    }\n}\n'
    sub = b'#usda 1.0\ndef Xform "Somewhere"\n{\n}\n'
    scene = _raw(tenant, bundles.zip_of({"scene.usda": layer, "sub/missing.usda": sub}), "refs.zip", wait=60).json()
    assert scene["state"] == "ready", scene
    warnings = " ".join(scene["summary"]["warnings"])
    assert "sub/missing.usda" in warnings and "hiviz-ingest-" not in warnings, warnings


def test_the_same_bytes_again_retry_an_ingest_that_failed_for_a_reason_not_theirs(tenant, workers, farm_env, blob_of):
    """A parser crash (here: recorded as one, as when the parser's entry point vanished during an
    upgrade) was answered to every later upload of the same bytes until the scene was deleted.
    A refusal of the bytes themselves still stands."""
    import redis

    from api.app.records import Records

    records = Records(redis.Redis.from_url(farm_env["HIVIZ_REDIS_URL"], decode_responses=True))
    data = bundles.cube_glb(size=1.75)
    first = _raw(tenant, data, "crash.glb", wait=60).json()
    assert first["state"] == "ready"
    records.set_blob(blob_of(first), state="failed", code="parser_crashed", reason="the parser exited (code 1)")
    assert tenant.get(f"/v1/scenes/{first['id']}").json()["state"] == "failed"
    again = _raw(tenant, data, "crash.glb", wait=60)
    assert again.json()["id"] == first["id"] and again.json()["state"] == "ready", again.text
    records.set_blob(blob_of(first), state="failed", code="malformed", reason="bad bytes")
    last = _raw(tenant, data, "crash.glb", wait=5)
    assert last.json().get("state") == "failed" or last.json().get("code") == "malformed", last.text


def test_a_refused_archive_renamed_as_its_refusal_says_is_ingested(tenant, workers):
    """Two scene files at the top of a zip are refused with 'keep one there (or name it like the
    archive)'; uploading the same bytes under the name of one of them was answered with the old
    refusal, since bundles are stored by content (found by the docs helper)."""
    data = bundles.zip_of({"a.glb": bundles.cube_glb(size=1.3), "b.glb": bundles.cube_glb(size=2.6)})
    refused = _raw(tenant, data, "both.zip", wait=60)
    assert refused.status_code == 422 and "several scene files" in refused.json()["detail"], refused.text
    renamed = _raw(tenant, data, "b.zip", wait=60).json()
    assert renamed["state"] == "ready" and renamed["filename"] == "b.zip", renamed
    lo, hi = renamed["summary"]["bounds"]
    assert abs((hi[0] - lo[0]) - 2.6) < 1e-3  # b.glb, the larger cube


def test_the_same_archive_under_two_names_is_the_two_scenes_its_names_pick(tenant, make_tenant, workers):
    """Bundles were stored by content alone, so a zip holding a.glb and b.glb, uploaded as a.zip
    by one tenant and as b.zip by another, was a's scene for both (found by the adversarial
    helper). Such a zip is now keyed by content and name; a zip with one scene is still one
    scene under any name."""
    data = bundles.zip_of({"a.glb": bundles.cube_glb(size=1.4), "b.glb": bundles.cube_glb(size=2.8)})
    first = _raw(tenant, data, "a.zip", wait=60).json()
    _, other = make_tenant("names")
    second = _raw(other, data, "b.zip", wait=60).json()
    sizes = []
    for scene in (first, second):
        assert scene["state"] == "ready", scene
        lo, hi = scene["summary"]["bounds"]
        sizes.append(round(hi[0] - lo[0], 3))
    assert sizes == [1.4, 2.8] and first["sha256"] != second["sha256"]
    single = bundles.zip_of({"scene.glb": bundles.cube_glb(size=1.9)})
    one, two = (_raw(tenant, single, name, wait=60).json() for name in ("x.zip", "y.zip"))
    assert one["id"] == two["id"] and one["sha256"] == hashlib.sha256(single).hexdigest()


def test_an_ingest_whose_worker_died_is_queued_again_at_once(redis_server, tmp_path):
    """A worker killed mid-ingest left the scene "ingesting" until RQ's own maintenance noticed,
    one to four minutes later. Now the first look at the scene after the worker's heartbeat ran
    out queues the ingest again (at most three runs in all). A database of its own keeps the
    session's workers off these ingests; the queued ones are run by a real RQ worker here."""
    import hashlib

    from rq import SimpleWorker
    from rq.job import Job, JobStatus

    from api.app.context import Context
    from api.app.scenes import INGEST_QUEUE, add_upload, scene_out, tenant_blob
    from api.app.settings import ApiSettings
    from api.app.uploads import Upload

    ctx = Context(ApiSettings(redis_url=redis_server.url.rsplit("/", 1)[0] + "/7",
                              storage_url=(tmp_path / "storage").as_uri()))
    data = bundles.cube_glb(size=1.1)
    path = tmp_path / "bundle.glb"
    path.write_bytes(data)
    sha = hashlib.sha256(data).hexdigest()
    scene, _ = add_upload(ctx, "t", Upload(path, "cube.glb", ".glb", sha, len(data)))
    sha = tenant_blob("t", sha)  # the tenant's blob of those bytes

    def worker_dies_running_it():
        job = Job.fetch(ctx.records.blob(sha)["rq_id"], connection=ctx.rq)
        Queue(INGEST_QUEUE, connection=ctx.rq).remove(job)
        job.set_status(JobStatus.STARTED)
        job.worker_name = "ghost"  # no heartbeat
        job.save()
        return job.id

    for attempt in (2, 3):
        lost = worker_dies_running_it()
        assert scene_out(ctx, scene).state == "ingesting"
        blob = ctx.records.blob(sha)
        assert blob["rq_id"] != lost and int(blob["attempts"]) == attempt
    SimpleWorker([INGEST_QUEUE], connection=ctx.rq).work(burst=True)
    assert scene_out(ctx, scene).state == "ready"
    ctx.records.set_blob(sha, state="ingesting")
    ctx.records.set_blob(sha, attempts=3)
    from api.app.scenes import enqueue_ingest

    enqueue_ingest(ctx, sha, ".glb", "cube.glb")
    worker_dies_running_it()
    out = scene_out(ctx, scene)
    assert out.state == "failed" and "lost 3 times" in out.reason


def test_a_scene_deleted_while_its_ingest_waits_can_be_uploaded_again(redis_server, tmp_path):
    """Deleting a scene whose ingest was still queued removed its bytes and record; the ingest
    then failed without the bytes and wrote the record back as failed, and every later upload
    of those bytes re-queued an ingest that could never find them (found by the
    adversarial helper). The stale ingest now records nothing, and the next upload stores the
    bytes again. A database of its own keeps the session's workers off these ingests."""
    import hashlib

    from rq import SimpleWorker

    from api.app.context import Context
    from api.app.scenes import INGEST_QUEUE, add_upload, delete_scene, scene_out, tenant_blob
    from api.app.settings import ApiSettings
    from api.app.uploads import Upload

    ctx = Context(ApiSettings(redis_url=redis_server.url.rsplit("/", 1)[0] + "/6",
                              storage_url=(tmp_path / "storage").as_uri()))
    data = bundles.cube_glb(size=1.2)
    sha = hashlib.sha256(data).hexdigest()
    blob = tenant_blob("alice", sha)

    def upload():
        path = tmp_path / "alice.glb"
        path.write_bytes(data)
        return add_upload(ctx, "alice", Upload(path, "cube.glb", ".glb", sha, len(data)))[0]

    delete_scene(ctx, "alice", upload()["id"])  # its ingest still waits in the queue
    SimpleWorker([INGEST_QUEUE], connection=ctx.rq).work(burst=True)
    assert ctx.records.blob(blob) == {}
    assert not (tmp_path / "storage" / "scenes" / f"{blob}.hvpack").exists()
    again = upload()
    SimpleWorker([INGEST_QUEUE], connection=ctx.rq).work(burst=True)
    assert scene_out(ctx, again).state == "ready"
    # A record left failed without its bytes (by a version before this fix): an upload mends it.
    ctx.records.set_blob(blob, state="failed", code="ingest_failed", reason="FileNotFoundError")
    (tmp_path / "storage" / "uploads" / f"{blob}.glb").unlink()
    mended = upload()
    SimpleWorker([INGEST_QUEUE], connection=ctx.rq).work(burst=True)
    assert scene_out(ctx, mended).state == "ready"


def test_a_scene_from_before_per_tenant_blobs_is_its_tenants_scene_again(redis_server, tmp_path):
    """A tenant's scene recorded under the bundle's own key (before blobs were per tenant) is
    what the tenant's upload of those bytes answers: not a second scene, stored and ingested
    again (found by the reviewing helper)."""
    import hashlib

    from api.app.context import Context
    from api.app.scenes import add_upload
    from api.app.settings import ApiSettings
    from api.app.uploads import Upload

    ctx = Context(ApiSettings(redis_url=redis_server.url.rsplit("/", 1)[0] + "/5",
                              storage_url=(tmp_path / "storage").as_uri()))
    ctx.r.flushdb()
    data = bundles.cube_glb(size=1.4)
    sha = hashlib.sha256(data).hexdigest()
    ctx.records.claim_blob(sha, ".glb", len(data))  # as the API before tenant_blob recorded it
    ctx.records.set_blob(sha, state="ready")
    old_id, _ = ctx.records.add_scene("t", sha, "cube.glb")
    path = tmp_path / "cube.glb"
    path.write_bytes(data)
    scene, created = add_upload(ctx, "t", Upload(path, "cube.glb", ".glb", sha, len(data)))
    assert (scene["id"], created) == (old_id, False)
    assert [s["id"] for s in ctx.records.scenes("t")] == [old_id]
    other, created = add_upload(ctx, "u", Upload(path, "cube.glb", ".glb", sha, len(data)))
    assert created and other["sha"] != sha  # another tenant: a blob of its own


def test_an_ingest_task_carries_no_storage_credentials(redis_server, tmp_path):
    """The API put its storage options (an S3 key and secret) into every ingest task's
    arguments, which RQ keeps in Redis and its AOF for a day (found by the deployment helper).
    The worker reads its own options, as it does for renders."""
    import hashlib

    from rq import SimpleWorker
    from rq.job import Job

    from api.app.context import Context
    from api.app.scenes import INGEST_QUEUE, add_upload, scene_out, tenant_blob
    from api.app.settings import ApiSettings
    from api.app.uploads import Upload

    ctx = Context(ApiSettings(redis_url=redis_server.url.rsplit("/", 1)[0] + "/4",
                              storage_url=(tmp_path / "storage").as_uri(),
                              storage_options={"auto_mkdir": True, "x_marks": "s3cr3t-key"}))
    ctx.r.flushdb()
    data = bundles.cube_glb(size=1.3)
    sha = hashlib.sha256(data).hexdigest()
    path = tmp_path / "cube.glb"
    path.write_bytes(data)
    scene, _ = add_upload(ctx, "t", Upload(path, "cube.glb", ".glb", sha, len(data)))
    job = Job.fetch(ctx.records.blob(tenant_blob("t", sha))["rq_id"], connection=ctx.rq)
    assert "storage_options" not in job.kwargs
    # Nor anywhere else in any task RQ holds (their arguments are stored compressed).
    tasks = [Job.fetch(k.decode().removeprefix("rq:job:"), connection=ctx.rq) for k in ctx.rq.keys("rq:job:*")
             if ctx.rq.type(k) == b"hash"]
    assert tasks and not [t for t in tasks if "s3cr3t-key" in repr((t.args, t.kwargs))]
    SimpleWorker([INGEST_QUEUE], connection=ctx.rq).work(burst=True)
    assert scene_out(ctx, scene).state == "ready"
