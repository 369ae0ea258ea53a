"""`hiviz render` run as a user runs it: a subprocess writing real files."""

import json
from pathlib import Path

import numpy as np
import OpenImageIO as oiio
import pytest

from renderer import images
from tests.ingest.library import library_scene

W, H = 80, 60


def read_png(path):
    inp = oiio.ImageInput.open(str(path))
    pixels = np.asarray(inp.read_image(oiio.UINT8))
    inp.close()
    return pixels


@pytest.fixture(scope="module")
def run_37(hiviz, scene_npz, camera_json, tmp_path_factory):
    out = tmp_path_factory.mktemp("out37")
    hiviz(
        "render",
        scene_npz,
        "--camera",
        camera_json,
        "--frames",
        "0-2",
        "--size",
        f"{W}x{H}",
        "--algorithm",
        "hzb",
        "--window",
        37,
        "--threads",
        2,
        "-o",
        out,
    )
    return out


def test_render_writes_the_output_layout(run_37):
    for frame in ("0000", "0001", "0002"):
        for name in (
            f"frames/{frame}.exr",
            f"frames/{frame}.png",
            f"work/{frame}.png",
            f"work/{frame}.exr",
            f"stats/{frame}.json",
        ):
            assert (run_37 / name).is_file(), name
    assert (run_37 / "windows.json").is_file()
    assert not list(run_37.rglob(".*tmp*")), "temporary files left behind"


def test_frame_exr_is_sane(run_37):
    channels = images.read_exr(run_37 / "frames/0001.exr")
    assert set(channels) == {"R", "G", "B", "A", "Z", "id.prim", "id.instance"}
    assert channels["Z"].shape == (H, W)
    hit = channels["id.prim"] != images.NO_HIT
    assert 0.1 < hit.mean() < 0.9  # the squares cover part of the frame, not all of it
    np.testing.assert_array_equal(channels["id.instance"] != images.NO_HIT, hit)
    assert set(np.unique(channels["id.prim"][hit])) <= {0, 1, 2, 3, 4}
    assert 4 in channels["id.prim"][hit]  # the triangle in front is seen
    z = channels["Z"]
    assert np.isinf(z[~hit]).all() and np.isfinite(z[hit]).all()
    assert 2.5 < z[hit].min() and z[hit].max() < 6  # camera about 4 m from the squares
    alpha = channels["A"].astype(np.float32)
    np.testing.assert_array_equal(alpha[hit], 1.0)
    np.testing.assert_array_equal(alpha[~hit], 0.0)
    assert (channels["R"].astype(np.float32)[hit] > 0).all()
    # The front triangle is nearer than the square it covers.
    assert (
        z[channels["id.prim"] == 4].max()
        < z[(channels["id.prim"] == 0) | (channels["id.prim"] == 1)].min()
    )
    preview = read_png(run_37 / "frames/0001.png")
    assert preview.shape == (H, W, 3)
    background = np.round(images.srgb_encode(np.array([0.18, 0.18, 0.2])) * 255)
    np.testing.assert_array_equal(preview[~hit], np.broadcast_to(background, preview[~hit].shape))


def test_stats_and_windows_agree(run_37):
    stats = json.loads((run_37 / "stats/0002.json").read_text())
    work = images.read_exr(run_37 / "work/0002.exr")
    assert stats["frame"] == 2 and (stats["width"], stats["height"]) == (W, H)
    complexity = stats["depth_complexity"]
    for name in ("pyramid", "polygon", "cube"):
        assert complexity[name] == pytest.approx(float(work[name].astype(np.float64).mean()))
    assert complexity["total"] == pytest.approx(
        complexity["pyramid"] + complexity["polygon"] + complexity["cube"]
    )
    assert complexity["polygon"] > 0

    windows = json.loads((run_37 / "windows.json").read_text())["windows"]
    assert len(windows) == 3 * 6  # 80x60 in 37-pixel windows: 3 columns, 2 rows
    frame2 = [w for w in windows if w["frame"] == 2]
    assert sum(w["rect"][2] * w["rect"][3] for w in frame2) == W * H
    assert {tuple(w["rect"]) for w in frame2} == {
        (x, y, min(37, W - x), min(37, H - y)) for x in (0, 37, 74) for y in (0, 37)
    }
    for w in windows:
        assert w["end"] >= w["start"] and w["render_ms"] >= 0
    for name, value in stats["counters"].items():
        assert value == pytest.approx(sum(w["counters"][name] for w in frame2)), name
    assert stats["windows"] == 6


def test_window_size_does_not_change_the_frames(hiviz, run_37, scene_npz, camera_json, tmp_path):
    hiviz(
        "render",
        scene_npz,
        "--camera",
        camera_json,
        "--frames",
        "0-2",
        "--size",
        f"{W}x{H}",
        "--algorithm",
        "hzb",
        "--window",
        512,
        "--threads",
        1,
        "-o",
        tmp_path,
    )
    for frame in ("0000", "0001", "0002"):
        whole = images.read_exr(tmp_path / f"frames/{frame}.exr")
        windowed = images.read_exr(run_37 / f"frames/{frame}.exr")
        for name, values in whole.items():
            np.testing.assert_array_equal(windowed[name], values, err_msg=f"{frame} {name}")
        np.testing.assert_array_equal(
            read_png(run_37 / f"frames/{frame}.png"), read_png(tmp_path / f"frames/{frame}.png")
        )


def test_zbuffer_and_no_temporal_give_the_same_frames(
    hiviz, run_37, scene_npz, camera_json, tmp_path
):
    hiviz(
        "render",
        scene_npz,
        "--camera",
        camera_json,
        "--frames",
        "1-2",
        "--size",
        f"{W}x{H}",
        "--algorithm",
        "zbuffer",
        "--no-temporal",
        "--window",
        64,
        "-o",
        tmp_path,
    )
    assert not (tmp_path / "frames/0000.exr").exists()
    for frame in ("0001", "0002"):
        reference = images.read_exr(tmp_path / f"frames/{frame}.exr")
        hzb = images.read_exr(run_37 / f"frames/{frame}.exr")
        for name, values in reference.items():
            np.testing.assert_array_equal(hzb[name], values, err_msg=f"{frame} {name}")


def test_without_a_camera_an_orbit_is_rendered(hiviz, scene_npz, tmp_path):
    hiviz("render", scene_npz, "--frames", "0-1", "--size", "32x24", "-o", tmp_path)
    first = images.read_exr(tmp_path / "frames/0000.exr")
    second = images.read_exr(tmp_path / "frames/0001.exr")
    assert (first["id.prim"] != images.NO_HIT).any()
    assert not np.array_equal(first["Z"], second["Z"])  # the camera moves


@pytest.mark.parametrize(
    "args, message",
    [
        (["--size", "0x10"], "--size"),
        (["--size", "big"], "--size"),
        (["--frames", "5-2"], "--frames"),
        (["--frames", "-3"], "--frames"),
        (["--algorithm", "raytrace"], "--algorithm"),
        (["--window", "0"], "--window"),
        (["--samples", "3"], "--samples"),
        (["--frames", "0-10000000"], "at most 1,000,000 frames"),  # ran for hours, growing to GBs
        (["--size", "16385x1"], "--size"),  # was named --width, which is no option
        (["--frames", "\u0663"], "--frames"),  # an Arabic-Indic digit, which \d matched
        (["--window", "big"], "--window"),
    ],
)
def test_bad_parameters_are_refused(hiviz, scene_npz, camera_json, tmp_path, args, message):
    result = hiviz("render", scene_npz, "--camera", camera_json, "-o", tmp_path, *args, check=False)
    assert result.returncode == 2, result.stderr
    assert message in result.stderr
    assert not (tmp_path / "frames").exists()


def test_invalid_camera_path_names_the_field(hiviz, scene_npz, tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text(
        json.dumps(
            {
                "version": 1,
                "keys": [{"time": 0, "position": [0, 0, 4], "look_at": [0, 0, 0], "fov_y": 200}],
            }
        )
    )
    result = hiviz("render", scene_npz, "--camera", bad, "-o", tmp_path / "out", check=False)
    assert result.returncode == 2
    assert "keys[0].fov_y: must be in (0, 180)" in result.stderr


def test_office_renders_from_its_own_camera(hiviz, tmp_path):
    result = hiviz(
        "render", "office:1", "--frames", "3-4", "--size", "48x32", "--window", 32, "-o", tmp_path
    )
    assert "scene camera 'walkthrough'" in result.stderr
    channels = images.read_exr(tmp_path / "frames/0004.exr")
    assert (
        channels["id.prim"] != images.NO_HIT
    ).mean() > 0.5  # inside the building: walls everywhere
    assert sorted(p.name for p in (tmp_path / "stats").iterdir()) == ["0003.json", "0004.json"]


def test_a_one_frame_scene_camera_needs_no_frames_option(hiviz, tmp_path):
    result = hiviz("render", "tower:2", "--size", "48x32", "--window", 32, "-o", tmp_path)
    assert "scene camera 'exterior'" in result.stderr
    assert sorted(p.name for p in (tmp_path / "stats").iterdir()) == ["0000.json"]
    channels = images.read_exr(tmp_path / "frames/0000.exr")
    assert (channels["id.prim"] != images.NO_HIT).any()  # the building is in view


def test_scene_camera_by_name_and_unknown_names(hiviz, scene_npz, tmp_path):
    named = tmp_path / "named.json"
    named.write_text(json.dumps({"version": 1, "scene_camera": "walkthrough"}))
    hiviz(
        "render",
        "office:1",
        "--camera",
        named,
        "--frames",
        "0",
        "--size",
        "16x16",
        "-o",
        tmp_path / "a",
    )
    assert (tmp_path / "a/frames/0000.exr").is_file()
    result = hiviz("render", scene_npz, "--camera", named, "-o", tmp_path / "b", check=False)
    assert result.returncode == 2 and "no camera 'walkthrough'" in result.stderr


def test_supersampled_windows_stitch_exactly(hiviz, scene_npz, camera_json, tmp_path):
    common = ["render", scene_npz, "--camera", camera_json, "--frames", "1", "--size", "90x75"]
    hiviz(*common, "--samples", 4, "--window", 512, "-o", tmp_path / "whole")
    hiviz(*common, "--samples", 4, "--window", 33, "-o", tmp_path / "windows")
    hiviz(*common, "--samples", 1, "--window", 512, "-o", tmp_path / "point")
    whole = images.read_exr(tmp_path / "whole/frames/0001.exr")
    windowed = images.read_exr(tmp_path / "windows/frames/0001.exr")
    for name, values in whole.items():
        np.testing.assert_array_equal(windowed[name], values, err_msg=name)
    # Supersampling really happened: edge pixels are partly covered.
    alpha = whole["A"].astype(np.float32)
    assert ((alpha > 0) & (alpha < 1)).any()
    point_alpha = images.read_exr(tmp_path / "point/frames/0001.exr")["A"].astype(np.float32)
    assert set(np.unique(point_alpha)) <= {0.0, 1.0}


def test_tiling_and_its_references_from_the_command_line(hiviz, scene_npz, camera_json, tmp_path):
    """The issue's comparison on one image: tiling at 64 samples (box and cosine hump) and point
    sampled, zbuffer and hzb supersampled at the same jittered 16 and 64 samples."""
    common = ["render", scene_npz, "--camera", camera_json, "--frames", "1", "--size", "90x75", "--window", 40]
    runs = {"tiling64": ["--algorithm", "tiling", "--samples", 64, "--filter", "box"],
            "cosine": ["--algorithm", "tiling", "--samples", 64, "--filter", "cosine"],
            "tiling1": ["--algorithm", "tiling", "--samples", 1],
            "zbuffer64": ["--algorithm", "zbuffer", "--samples", 64],
            "hzb64": ["--algorithm", "hzb", "--samples", 64],
            "hzb16": ["--algorithm", "hzb", "--samples", 16],
            "zbuffer16": ["--algorithm", "zbuffer", "--samples", 16]}
    frames = {}
    for name, args in runs.items():
        hiviz(*common, *args, "-o", tmp_path / name)
        frames[name] = images.read_exr(tmp_path / name / "frames/0001.exr")
    alpha = {name: f["A"].astype(np.float32) for name, f in frames.items()}
    assert ((alpha["tiling64"] > 0) & (alpha["tiling64"] < 1)).any()  # antialiased edges
    np.testing.assert_array_equal(alpha["tiling64"], alpha["zbuffer64"])  # same samples, same coverage
    np.testing.assert_array_equal(alpha["hzb64"], alpha["zbuffer64"])
    np.testing.assert_array_equal(alpha["hzb16"], alpha["zbuffer16"])
    for c in "RGB":
        diff = np.abs(frames["tiling64"][c].astype(np.float32) - frames["zbuffer64"][c].astype(np.float32))
        assert (diff <= 2 / 255).mean() >= 0.999, c
    assert set(np.unique(alpha["tiling1"])) <= {0.0, 1.0}
    assert not np.array_equal(frames["cosine"]["R"], frames["tiling64"]["R"])  # the kernel reaches past a pixel


def test_an_out_folder_of_other_files_is_refused_and_loses_nothing(hiviz, scene_npz, tmp_path):
    """OUT/'s frames/, work/, stats/ and timing/ were deleted before a render, whatever was in
    them: a user's own files too, and with `-o ""` those of the current folder."""
    mine = tmp_path / "notes.txt"
    mine.write_text("mine")
    result = hiviz("render", scene_npz, "--frames", "0-0", "--size", "32x24", "-o", tmp_path, check=False)
    assert result.returncode == 1 and "holds no earlier render" in " ".join(result.stderr.split()), result.stderr
    assert mine.read_text() == "mine" and not (tmp_path / "frames").exists()
    out = tmp_path / "out"
    hiviz("render", scene_npz, "--frames", "0-1", "--size", "32x24", "-o", out)
    hiviz("render", scene_npz, "--frames", "0-0", "--size", "32x24", "-o", out)  # an earlier render's: replaced
    assert sorted(p.name for p in (out / "frames").iterdir()) == ["0000.exr", "0000.png"]
    precious = out / "frames" / "precious.txt"
    precious.write_text("keep")
    result = hiviz("render", scene_npz, "--frames", "0-0", "--size", "32x24", "-o", out, check=False)
    assert result.returncode == 1 and "precious.txtisnotafilearenderwrote" in "".join(result.stderr.split())
    assert precious.read_text() == "keep" and (out / "frames" / "0000.exr").exists()


def test_a_scene_cameras_path_may_give_its_own_frames_and_fps(hiviz, tmp_path):
    """DESIGN.md: with scene_camera, frames and fps *default* to the scene's animation. Given,
    they were ignored: all 48 frames at the scene's 24 fps (found by the CLI-testing helper)."""
    four = tmp_path / "four.json"
    four.write_text(json.dumps({"version": 1, "scene_camera": "walkthrough", "frames": [0, 3], "fps": 12}))
    hiviz("render", "office:1", "--size", "48x32", "--camera", four, "-o", tmp_path / "four")
    assert len(list((tmp_path / "four" / "frames").glob("*.exr"))) == 4
    at12, at24 = tmp_path / "at12.json", tmp_path / "at24.json"
    at12.write_text(json.dumps({"version": 1, "scene_camera": "walkthrough", "frames": [6, 6], "fps": 12}))
    at24.write_text(json.dumps({"version": 1, "scene_camera": "walkthrough", "frames": [12, 12]}))
    hiviz("render", "office:1", "--size", "48x32", "--camera", at12, "-o", tmp_path / "at12")
    hiviz("render", "office:1", "--size", "48x32", "--camera", at24, "-o", tmp_path / "at24")
    half = images.read_exr(tmp_path / "at12" / "frames" / "0006.exr")
    full = images.read_exr(tmp_path / "at24" / "frames" / "0012.exr")
    assert all(np.array_equal(half[k], full[k]) for k in full)  # frame 6 at 12 fps is 0.5 s in


def test_the_window_may_be_auto_as_in_a_job_spec(hiviz, scene_npz, tmp_path):
    hiviz("render", scene_npz, "--frames", "0-1", "--size", "96x64", "--window", "auto", "-o", tmp_path / "auto")
    assert json.loads((tmp_path / "auto" / "plan.json").read_text())["window_size"] >= 32
    assert len(list((tmp_path / "auto" / "frames").glob("*.exr"))) == 2


def test_root_lets_a_scene_file_read_its_library(hiviz, tmp_path):
    """A local glTF whose buffer is in ../lib/ renders with --root as its self-contained copy
    does; the frames equal bit for bit. On a farm --root is refused: the workers would read the
    file without it."""
    library = library_scene(tmp_path / "library")
    alone = library_scene(tmp_path / "copy", buffer_uri="tri.bin")
    args = ("--frames", "0", "--size", "48x32", "--algorithm", "tiling", "--samples", "64")
    refused = hiviz("render", library, *args, "-o", tmp_path / "refused", check=False)
    assert refused.returncode == 2 and "--root" in refused.stderr
    hiviz("render", library, *args, "--root", tmp_path / "library", "-o", tmp_path / "with-root")
    hiviz("render", alone, *args, "-o", tmp_path / "alone")
    got = images.read_exr(tmp_path / "with-root" / "frames" / "0000.exr")
    want = images.read_exr(tmp_path / "alone" / "frames" / "0000.exr")
    assert all(np.array_equal(got[k], want[k]) for k in want)
    assert want["A"].max() > 0  # the triangle is in the frame
    farm = hiviz("render", library, *args, "--root", tmp_path / "library", "--farm", "redis://127.0.0.1:1",
                 "-o", tmp_path / "farm", check=False)
    assert farm.returncode == 2 and "hiviz ingest" in " ".join(farm.stderr.split())


def test_naming_a_skipped_scene_camera_says_why(hiviz, tmp_path):
    cameras = Path(__file__).parents[1] / "data" / "ingest" / "gltf-khronos" / "Cameras" / "Cameras.gltf"
    named = tmp_path / "camera1.json"
    named.write_text(json.dumps({"version": 1, "scene_camera": "camera1"}))
    result = hiviz("render", cameras, "--camera", named, "--frames", "0", "-o", tmp_path / "out", check=False)
    assert result.returncode == 2
    assert "orthographic cameras are not supported" in " ".join(result.stderr.replace("│", " ").split())


def test_an_unreachable_farm_is_one_line(hiviz, tmp_path):
    from worker.redis_server import free_port

    run = hiviz("render", "office:1", "--frames", "0", "--size", "48x32", "--farm",
                f"redis://127.0.0.1:{free_port()}", "-o", tmp_path / "out", check=False)
    assert run.returncode == 1 and "the farm's Redis" in run.stderr and "Traceback" not in run.stderr


def test_a_windows_depth_complexity_is_its_share_of_the_frames_total(hiviz, scene_npz, camera_json, tmp_path):
    """The frame's total depth complexity is the mean of its work images' sum; each window's
    record carries its sum (work_total), for every algorithm. Tiling's showed 0.00 per window and
    twice the cells visited per frame (found by the dashboard helper)."""
    for algorithm, samples in (("tiling", 64), ("hzb", 1)):
        out = tmp_path / algorithm
        hiviz("render", scene_npz, "--camera", camera_json, "--frames", "0", "--size", "80x60",
              "--window", "32", "--algorithm", algorithm, "--samples", samples, "-o", out)
        stats = json.loads((out / "stats" / "0000.json").read_text())
        dc = stats["depth_complexity"]
        windows = json.loads((out / "windows.json").read_text())["windows"]
        total = sum(w["counters"]["work_total"] for w in windows) / (80 * 60)
        assert abs(total - dc["total"]) < 1e-6 * max(1.0, dc["total"]) and total > 0
        if algorithm == "tiling":
            cells = sum(w["counters"]["cells_visited_cube"] + w["counters"]["cells_visited_polygon"]
                        for w in windows) / (80 * 60)
            assert dc["pyramid"] == 0 and abs(dc["total"] - cells) < 1e-2 * cells
