"""The files that close a job: archive.zip members and windows.json, read back as a user would."""

import json
import zipfile

from renderer.outputs import WindowRecord, json_with_rows, write_windows_json
from worker.storage import JobStore


def test_archive_stores_compressed_members_and_deflates_text(tmp_path):
    store = JobStore.at(tmp_path)
    files = {
        "frames/0000.exr": b"\x76\x2f\x31\x01" + bytes(range(256)) * 40,
        "frames/0000.png": b"\x89PNG" + bytes(4000),
        "extra/bundle.zip": b"PK" + bytes(4000),
        "stats/0000.json": json.dumps({"frame": 0, "counts": list(range(500))}).encode(),
        "report.html": b"<html>" + b"<td>1</td>" * 500 + b"</html>",
    }
    for rel, data in files.items():
        store.storage.write_bytes(rel, data)
    store.write_part(0, "w0000", {}, {"frame": 0})  # parts never go into the archive
    store.write_archive()

    with zipfile.ZipFile(tmp_path / "archive.zip") as zf:
        members = {info.filename: info for info in zf.infolist()}
        assert set(members) == set(files)
        for rel, data in files.items():
            assert zf.read(rel) == data
        assert [i.filename for i in zf.infolist() if i.flag_bits & 0x08] == []  # no data descriptors
    stored = {rel for rel, info in members.items() if info.compress_type == zipfile.ZIP_STORED}
    assert stored == {"frames/0000.exr", "frames/0000.png", "extra/bundle.zip"}
    for rel in ("stats/0000.json", "report.html"):
        assert members[rel].compress_type == zipfile.ZIP_DEFLATED
        assert members[rel].compress_size < members[rel].file_size / 2
    # Built in the store's scratch space and renamed in: nothing left behind.
    assert not (tmp_path / ".staging").exists()


def test_windows_json_is_json_with_one_record_per_line(tmp_path):
    records = [
        WindowRecord(
            frame=f,
            window=w,
            rect=(64 * w, 0, 64, 64),
            start=0.5 * f,
            end=0.5 * f + 0.1,
            render_ms=12.5,
            counters={"nodes_visited": 10 * w, "time_total_ms": 1.25, "label": "not a number"},
            worker="h.1",
        )
        for f in (1, 0)
        for w in (1, 0)
    ]
    write_windows_json(tmp_path, records, {"width": 128, "height": 64, "t0": 1.5})
    text = (tmp_path / "windows.json").read_text()
    data = json.loads(text)
    assert {k: data[k] for k in ("width", "height", "t0")} == {
        "width": 128,
        "height": 64,
        "t0": 1.5,
    }
    assert [(r["frame"], r["window"]) for r in data["windows"]] == [(0, 0), (0, 1), (1, 0), (1, 1)]
    first = data["windows"][0]
    assert first == {
        "frame": 0,
        "window": 0,
        "rect": [0, 0, 64, 64],
        "start": 0.0,
        "end": 0.1,
        "render_ms": 12.5,
        "counters": {"nodes_visited": 0, "time_total_ms": 1.25},
        "worker": "h.1",
    }
    assert len(text.splitlines()) == 2 + len(records)


def test_json_with_rows_round_trips_and_wants_the_list_last():
    for data in ({"a": 1, "rows": []}, {"a": [1, {"b": None}], "rows": [{"x": 1.5}, [2, 3], "s"]}):
        assert json.loads(json_with_rows(data, "rows")) == data
    try:
        json_with_rows({"rows": [], "a": 1}, "rows")
    except ValueError as exc:
        assert "last" in str(exc)
    else:
        raise AssertionError("a list that is not the last key was accepted")
