"""Result downloads of a finished job: the files of the job's listing only, with ETags and byte
ranges, as a client resuming a download uses them."""

from __future__ import annotations

import io
import json
import zipfile

import numpy as np


def test_frame_files_and_json(finished_job, storage_root):
    client, job = finished_job
    base = f"/v1/jobs/{job['id']}"
    for n in range(4):
        png = client.get(f"{base}/frames/{n}.png")
        assert png.status_code == 200 and png.headers["content-type"] == "image/png"
        on_disk = storage_root / "jobs" / job["id"] / "frames" / f"{n:04d}.png"
        assert png.content == on_disk.read_bytes()
        exr = client.get(f"{base}/frames/{n}.exr")
        assert exr.content[:4] == b"\x76\x2f\x31\x01"  # OpenEXR magic
        assert client.get(f"{base}/work/{n}.png").content[:8] == b"\x89PNG\r\n\x1a\n"
        stats = client.get(f"{base}/stats/{n}.json").json()
        assert stats["frame"] == n and stats["windows"] == 4
        frame_windows = client.get(f"{base}/windows/{n}.json").json()
        assert sorted(w["window"] for w in frame_windows) == [0, 1, 2, 3]
    windows = client.get(f"{base}/windows.json").json()
    assert windows["width"] == 64 and len(windows["windows"]) == 16
    assert all(w["render_ms"] > 0 and w["worker"].startswith("apitest-w")
               for w in windows["windows"])


def test_archive_holds_every_result(finished_job):
    client, job = finished_job
    response = client.get(f"/v1/jobs/{job['id']}/archive.zip")
    assert response.headers["content-type"] == "application/zip"
    assert "attachment" in response.headers["content-disposition"]
    names = set(zipfile.ZipFile(io.BytesIO(response.content)).namelist())
    expected = {f"frames/{n:04d}.{ext}" for n in range(4) for ext in ("png", "exr")}
    assert expected | {"windows.json", "job.json"} <= names
    assert not any(n.startswith("parts/") for n in names)


def test_range_requests_and_etags(finished_job):
    client, job = finished_job
    url = f"/v1/jobs/{job['id']}/frames/2.exr"
    whole = client.get(url)
    size = len(whole.content)
    etag = whole.headers["etag"]
    assert whole.headers["accept-ranges"] == "bytes" and int(whole.headers["content-length"]) == size
    part = client.get(url, headers={"Range": "bytes=10-99"})
    assert part.status_code == 206 and part.content == whole.content[10:100]
    assert part.headers["content-range"] == f"bytes 10-99/{size}"
    tail = client.get(url, headers={"Range": "bytes=-50"})
    assert tail.status_code == 206 and tail.content == whole.content[-50:]
    rest = client.get(url, headers={"Range": f"bytes={size - 7}-"})
    assert rest.content == whole.content[-7:]
    # A resumed download stitches back into the same bytes.
    halves = client.get(url, headers={"Range": f"bytes=0-{size // 2 - 1}"}).content + client.get(
        url, headers={"Range": f"bytes={size // 2}-", "If-Range": etag}).content
    assert halves == whole.content
    outside = client.get(url, headers={"Range": f"bytes={size + 10}-"})
    assert outside.status_code == 416 and outside.headers["content-range"] == f"bytes */{size}"
    # Positions of any length: past 4300 digits int() refuses them (it was a 500).
    far = client.get(url, headers={"Range": "bytes=" + "9" * 4301 + "-"})
    assert far.status_code == 416 and len(far.json()["detail"]) < 200
    ending = client.get(url, headers={"Range": "bytes=0-" + "9" * 4301})
    assert ending.status_code == 206 and ending.content == whole.content
    assert client.get(url, headers={"Range": "bytes=-" + "9" * 4301}).content == whole.content
    assert client.get(url, headers={"If-None-Match": etag}).status_code == 304
    stale = client.get(url, headers={"Range": "bytes=0-9", "If-Range": '"stale"'})
    assert stale.status_code == 200 and stale.content == whole.content
    head = client.head(url)
    assert head.status_code == 200 and int(head.headers["content-length"]) == size
    assert head.content == b""
    other = client.get(f"/v1/jobs/{job['id']}/frames/3.exr")
    assert other.headers["etag"] != etag


def test_frames_are_the_farm_render(finished_job, tmp_path):
    import OpenImageIO as oiio

    client, job = finished_job
    target = tmp_path / "frame.exr"
    target.write_bytes(client.get(f"/v1/jobs/{job['id']}/frames/1.exr").content)
    buf = oiio.ImageBuf(str(target))
    assert (buf.spec().width, buf.spec().height) == (64, 64)
    pixels = buf.get_pixels(oiio.FLOAT)
    assert np.isfinite(pixels[..., :4]).all() and pixels[..., 3].max() > 0  # something was hit


def test_missing_and_hostile_names(finished_job):
    client, job = finished_job
    base = f"/v1/jobs/{job['id']}"
    missing = client.get(f"{base}/frames/7.png")  # the job has frames 0-3
    assert missing.status_code == 404 and missing.json()["type"] == "/problems/not-found"
    assert "frame 7 is not one of" in missing.json()["detail"] and "(0-3)" in missing.json()["detail"]
    for path in ("/frames/..%2F..%2Fjob.json.png", "/frames/-1.png", "/frames/0.txt",
                 "/frames/%2e%2e/plan.png", "/../../etc/passwd", "/frames/1e3.png",
                 "/stats/0.json/../../plan.json"):
        response = client.get(base + path)
        assert response.status_code in (404, 422), (path, response.status_code)
        assert "plan" not in response.text or response.status_code != 200


def test_job_record_matches_the_files(finished_job):
    client, job = finished_job
    archive = zipfile.ZipFile(io.BytesIO(client.get(f"/v1/jobs/{job['id']}/archive.zip").content))
    record = json.loads(archive.read("job.json"))
    assert record["state"] == "finished" and record["id"] == job["id"]
    assert record["plan"]["windows"] == job["windows_per_frame"]
