"""Image files round-trip through real files and OpenImageIO."""

import os
from pathlib import Path

import numpy as np
import OpenImageIO as oiio
import pytest

from renderer import images

H, W = 5, 7


def frame_arrays(seed=0):
    rng = np.random.default_rng(seed)
    rgba = rng.random((H, W, 4), dtype=np.float32)
    rgba[..., :3] *= rgba[..., 3:4]  # premultiplied
    rgba[0, 0] = (3000.5, 0.0, 0.25, 1.0)  # beyond 8 bits, within half
    z = rng.random((H, W), dtype=np.float32) * 100
    z[1, 2] = np.inf
    prim = rng.integers(0, 2**32 - 1, (H, W), dtype=np.uint32)
    prim[0, :3] = (0, 16_777_217, images.NO_HIT)  # 2^24 + 1 is not exact as float32
    inst = rng.integers(0, 40_000, (H, W), dtype=np.uint32)
    inst[1, 2] = images.NO_HIT
    return rgba, z, prim, inst


def read_png(path):
    inp = oiio.ImageInput.open(str(path))
    spec = inp.spec()
    pixels = inp.read_image(oiio.UINT8)
    inp.close()
    return spec, np.asarray(pixels)


def test_exr_round_trip_keeps_ids_exactly_and_z_as_float(tmp_path):
    rgba, z, prim, inst = frame_arrays()
    path = tmp_path / "0000.exr"
    images.write_exr(path, rgba, z, prim, inst, metadata={"hiviz:frame": 7})
    channels = images.read_exr(path)
    assert set(channels) == {"R", "G", "B", "A", "Z", "id.prim", "id.instance"}
    assert channels["R"].dtype == np.float16 and channels["Z"].dtype == np.float32
    np.testing.assert_array_equal(channels["Z"], z)
    np.testing.assert_array_equal(channels["id.prim"], prim)
    np.testing.assert_array_equal(channels["id.instance"], inst)
    assert channels["id.prim"][0, 1] == 16_777_217
    for i, name in enumerate("RGBA"):
        np.testing.assert_array_equal(channels[name], rgba[..., i].astype(np.float16))
    # What a compositor sees: the parts and their channel types, through OIIO directly.
    inp = oiio.ImageInput.open(str(path))
    assert inp.spec().getattribute("oiio:subimagename") == "rgba"
    assert inp.spec().getattribute("hiviz:frame") == 7
    assert [str(f) for f in inp.spec().channelformats] == ["half"] * 4 + ["float"]
    assert inp.seek_subimage(1, 0)
    assert inp.spec().getattribute("oiio:subimagename") == "id"
    assert str(inp.spec().format) == "uint"
    inp.close()


def test_exr_float_color(tmp_path):
    rgba, z, prim, inst = frame_arrays(1)
    images.write_exr(tmp_path / "f.exr", rgba, z, prim, inst, color="float")
    channels = images.read_exr(tmp_path / "f.exr")
    np.testing.assert_array_equal(np.stack([channels[c] for c in "RGBA"], axis=2), rgba)


def test_exr_refuses_bad_arrays(tmp_path):
    rgba, z, prim, inst = frame_arrays()
    with pytest.raises(ValueError, match="uint32"):
        images.write_exr(tmp_path / "x.exr", rgba, z, prim.astype(np.float32), inst)
    with pytest.raises(ValueError, match="shape"):
        images.write_exr(tmp_path / "x.exr", rgba, z[:-1], prim, inst)
    assert list(tmp_path.iterdir()) == []


def test_png_preview_composites_over_background_in_srgb(tmp_path):
    rgba = np.zeros((2, 3, 4), dtype=np.float32)
    rgba[0, 0] = (1.0, 0.0, 0.0, 1.0)  # opaque red
    rgba[0, 1] = (0.0, 0.0, 0.0, 0.0)  # empty: the background
    rgba[0, 2] = (0.5, 0.5, 0.5, 0.5)  # half-covered grey 1.0 (premultiplied)
    rgba[1, 0] = (0.5, 0.5, 0.5, 1.0)  # linear 0.5 is sRGB 0.7354
    rgba[1, 1] = (8.0, -1.0, 0.0, 1.0)  # out of range is clipped
    path = tmp_path / "preview.png"
    images.write_png_preview(path, rgba, background=(0.0, 0.0, 1.0))
    spec, pixels = read_png(path)
    assert (spec.nchannels, spec.width, spec.height) == (3, 3, 2)
    assert pixels[0, 0].tolist() == [255, 0, 0]
    assert pixels[0, 1].tolist() == [0, 0, 255]
    over = images.srgb_encode(np.array([0.5, 0.5, 1.0]))
    assert pixels[0, 2].tolist() == np.round(over * 255).astype(int).tolist()
    assert pixels[1, 0].tolist() == [188, 188, 188]
    assert pixels[1, 1].tolist() == [255, 0, 0]


def test_work_png_uses_one_fixed_log_scale(tmp_path):
    work = np.array([[0, 1, 3, 255, 5000]], dtype=np.float32)
    images.write_work_png(tmp_path / "w.png", work)
    spec, pixels = read_png(tmp_path / "w.png")
    assert spec.nchannels == 1
    # log2(1 + c) / 8: 0, 0.125, 0.25, 1, clipped to 1.
    assert pixels[..., 0].tolist() == [[0, 32, 64, 255, 255]]
    # The same count gives the same grey whatever else is in the frame.
    images.write_work_png(tmp_path / "w2.png", np.array([[3, 0]], dtype=np.float32))
    assert read_png(tmp_path / "w2.png")[1][0, 0, 0] == 64
    images.write_work_png(tmp_path / "w3.png", np.array([[3, 0]], dtype=np.float32), vmax=3)
    assert read_png(tmp_path / "w3.png")[1][0, 0, 0] == 255


def test_work_exr_round_trip(tmp_path):
    work = {
        "pyramid": np.arange(12, dtype=np.float32).reshape(3, 4) / 16,
        "polygon": np.full((3, 4), 2.5, dtype=np.float32),
    }
    images.write_work_exr(tmp_path / "w.exr", work)
    channels = images.read_exr(tmp_path / "w.exr")
    assert set(channels) == set(work)
    for name, values in work.items():
        np.testing.assert_array_equal(channels[name], values)


def test_a_failed_write_leaves_no_file_and_keeps_the_old_one(tmp_path):
    rgba, z, prim, inst = frame_arrays()
    path = tmp_path / "0000.exr"
    images.write_exr(path, rgba, z, prim, inst)
    before = path.read_bytes()
    with pytest.raises(RuntimeError), images.atomic_path(path) as temporary:
        temporary.write_bytes(b"half a file")
        raise RuntimeError("crash while writing")
    assert path.read_bytes() == before
    assert os.listdir(tmp_path) == ["0000.exr"]


def test_writes_replace_atomically_and_create_folders(tmp_path):
    path = tmp_path / "deep" / "frames" / "0001.png"
    images.write_png_preview(path, np.ones((2, 2, 4), dtype=np.float32))
    images.write_png_preview(path, np.zeros((2, 2, 4), dtype=np.float32))
    assert os.listdir(path.parent) == ["0001.png"]
    assert read_png(path)[1][0, 0].tolist() == [118, 118, 124]  # the default background


def test_srgb8_table_matches_the_transfer_function():
    linear = np.concatenate(
        [
            np.linspace(-0.1, 1.2, 200_001),
            images._SRGB8_THRESHOLDS,
            np.nextafter(images._SRGB8_THRESHOLDS, 0),
        ]
    ).astype(np.float32)
    expected = np.round(images.srgb_encode(linear.astype(np.float64)) * 255).astype(np.uint8)
    mismatches = np.count_nonzero(images.srgb8(linear) != expected)
    assert mismatches == 0
    assert images.srgb8(np.array([0.0, 1.0, 0.5], np.float32)).tolist() == [0, 255, 188]


SHORT_WRITE = """
import resource, signal, sys
import numpy as np
from renderer import images
from tests.images.test_images import frame_arrays
kind, target, limit = sys.argv[1], sys.argv[2], int(sys.argv[3])
rgba, z, prim, inst = frame_arrays()
signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # a write past the limit fails (EFBIG), as on a full disk
resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))
try:
    if kind == "exr":
        images.write_exr(target, rgba, z, prim, inst)
    else:
        images.write_png_preview(target, rgba)
except OSError as exc:
    print("OSError", exc)
"""


@pytest.mark.parametrize("kind", ["exr", "png"])
def test_a_write_that_runs_out_of_disk_raises_and_publishes_nothing(tmp_path, kind):
    """A full disk made the EXR writer lose the file's last buffered bytes without a word (and
    the PNG writer report the failure only when closing, which was not checked): a truncated
    frame was renamed into place, and the farm marked the frame done (found by the reliability
    helper). Each process here may write files of at most `limit` bytes, a little less than the
    image needs: the writer raises and the target is never created."""
    import subprocess
    import sys

    whole = tmp_path / f"whole.{kind}"
    rgba, z, prim, inst = frame_arrays()
    if kind == "exr":
        images.write_exr(whole, rgba, z, prim, inst)
    else:
        images.write_png_preview(whole, rgba)
    size = whole.stat().st_size
    root = Path(__file__).resolve().parents[2]
    for short in (100, 3000, 20000):
        target = tmp_path / f"short{short}.{kind}"
        out = subprocess.run([sys.executable, "-c", SHORT_WRITE, kind, str(target), str(size - short)],
                             check=False, capture_output=True, text=True, timeout=120, cwd=root)
        assert out.returncode == 0, out.stderr
        assert out.stdout.startswith("OSError"), (short, out.stdout, out.stderr[-500:])
        assert not target.exists(), short
        assert os.listdir(tmp_path) == [whole.name]  # no temporary left either
