"""write_outputs: the files a frame leaves, from stitched window results (no core needed)."""

import json
from types import SimpleNamespace

import numpy as np
import pytest

from renderer import images
from renderer.outputs import FrameImages, WindowRecord, write_outputs, write_windows_json


def window_result(rect, value):
    _, _, w, h = rect
    return SimpleNamespace(
        rgba=np.full((h, w, 4), value, np.float32),
        z=np.full((h, w), value, np.float32),
        prim_id=np.full((h, w), value, np.uint32),
        instance_id=np.full((h, w), 7, np.uint32),
        work={
            "pyramid": np.full((h, w), 1.0, np.float32),
            "polygon": np.full((h, w), value, np.float32),
            "cube": np.zeros((h, w), np.float32),
        },
    )


def test_stitched_frame_files_and_stats(tmp_path):
    rects = [(0, 0, 4, 3), (4, 0, 2, 3)]  # a 6x3 frame, the second window partial
    frame = FrameImages.empty(6, 3)
    records = []
    for index, rect in enumerate(rects):
        frame.paste(rect, window_result(rect, index + 1))
        records.append(
            WindowRecord(
                frame=5,
                window=index,
                rect=rect,
                start=0.1 * index,
                end=0.1 * index + 0.05,
                render_ms=50.0,
                counters={"nodes_visited": np.uint64(10 + index), "time_total_ms": 1.5},
            )
        )
    stats = write_outputs(tmp_path, 5, frame, records, info={"algorithm": "hzb"})
    write_windows_json(tmp_path, records, info={"width": 6, "height": 3})

    for name in (
        "frames/0005.exr",
        "frames/0005.png",
        "work/0005.png",
        "work/0005.exr",
        "stats/0005.json",
        "windows.json",
    ):
        assert (tmp_path / name).is_file(), name
    channels = images.read_exr(tmp_path / "frames/0005.exr")
    assert channels["id.prim"].tolist() == [[1, 1, 1, 1, 2, 2]] * 3
    assert channels["Z"][0, 5] == 2.0
    work = images.read_exr(tmp_path / "work/0005.exr")
    assert set(work) == {"pyramid", "polygon", "cube", "total"}
    np.testing.assert_array_equal(work["total"], work["pyramid"] + work["polygon"])

    on_disk = json.loads((tmp_path / "stats/0005.json").read_text())
    assert on_disk == stats
    assert on_disk["frame"] == 5 and on_disk["algorithm"] == "hzb" and on_disk["windows"] == 2
    assert on_disk["counters"] == {"nodes_visited": 21, "time_total_ms": 3.0}
    # Means over the 18 pixels: polygon is 1 on 12 pixels and 2 on 6.
    assert on_disk["depth_complexity"]["polygon"] == (12 * 1 + 6 * 2) / 18
    assert on_disk["depth_complexity"]["total"] == pytest.approx(1.0 + (12 * 1 + 6 * 2) / 18)

    windows = json.loads((tmp_path / "windows.json").read_text())
    assert windows["width"] == 6
    assert [w["rect"] for w in windows["windows"]] == [[0, 0, 4, 3], [4, 0, 2, 3]]
    assert windows["windows"][1]["counters"]["nodes_visited"] == 11
