"""The fast encoding paths give the same pixels as the plain definitions they replace."""

import numpy as np

from renderer import images


def reference_srgb8(values: np.ndarray) -> np.ndarray:
    with np.errstate(invalid="ignore"):
        return np.searchsorted(images._SRGB8_THRESHOLDS, values, side="right").astype(np.uint8)


def test_srgb8_bucket_tables_equal_the_threshold_search_at_every_edge():
    buckets = np.arange(1 << 16, dtype=np.uint32) << 16
    thresholds = images._SRGB8_THRESHOLDS.astype(np.float32)
    near, down, up = [thresholds], thresholds, thresholds
    for _ in range(3):  # a few float32 steps either side of every threshold
        down, up = np.nextafter(down, np.float32(-1)), np.nextafter(up, np.float32(2))
        near += [down, up]
    rng = np.random.default_rng(5)
    values = np.concatenate(
        [
            buckets.view(np.float32),  # first value of every bucket
            (buckets | 0xFFFF).view(np.float32),  # last value of every bucket
            *near,
            rng.integers(0, 2**32, 1_000_000, dtype=np.uint64).astype(np.uint32).view(np.float32),
            np.array(
                [0.0, -0.0, np.inf, -np.inf, np.nan, -np.nan, 1e-45, -1e-45, 1.0, 2.0],
                dtype=np.float32,
            ),
        ]
    )
    assert np.array_equal(images.srgb8(values), reference_srgb8(values))


def test_srgb8_of_float64_still_searches_in_float64():
    # A float64 just below a threshold must not be rounded up to it by a float32 shortcut.
    below = np.nextafter(images._SRGB8_THRESHOLDS, 0)
    assert np.array_equal(images.srgb8(below), reference_srgb8(below))


def test_exr_channels_survive_strided_and_float64_input(tmp_path):
    rng = np.random.default_rng(2)
    h, w = 6, 9
    # Channel-last views of channel-first arrays, a strided Z and ids: nothing contiguous.
    rgba = np.moveaxis(rng.random((4, h, w)), 0, 2)  # float64
    z = rng.random((h, 2 * w), dtype=np.float32)[:, ::2]
    prim = rng.integers(0, 2**32, (w, h), dtype=np.uint32).T
    inst = rng.integers(0, 2**32, (h, w), dtype=np.uint32)[::-1]
    images.write_exr(tmp_path / "f.exr", rgba, z, prim, inst)
    channels = images.read_exr(tmp_path / "f.exr")
    for i, name in enumerate("RGBA"):
        expected = rgba[..., i].astype(np.float32).astype(np.float16)
        assert channels[name].tobytes() == expected.tobytes(), name
    np.testing.assert_array_equal(channels["Z"], z)
    np.testing.assert_array_equal(channels["id.prim"], prim)
    np.testing.assert_array_equal(channels["id.instance"], inst)

    work = {
        "pyramid": rng.random((h, w), dtype=np.float32).T.copy().T,
        "cube": np.asfortranarray(rng.random((h, w))),
    }
    images.write_work_exr(tmp_path / "w.exr", work)
    read = images.read_exr(tmp_path / "w.exr")
    for name, values in work.items():
        np.testing.assert_array_equal(read[name], values.astype(np.float32))


def test_exr_writes_are_deterministic(tmp_path):
    rng = np.random.default_rng(3)
    rgba = rng.random((8, 8, 4), dtype=np.float32)
    z = rng.random((8, 8), dtype=np.float32)
    ids = rng.integers(0, 100, (8, 8), dtype=np.uint32)
    images.write_exr(tmp_path / "a.exr", rgba, z, ids, ids, metadata={"hiviz:frame": 1})
    images.write_exr(tmp_path / "b.exr", rgba, z, ids, ids, metadata={"hiviz:frame": 1})
    assert (tmp_path / "a.exr").read_bytes() == (tmp_path / "b.exr").read_bytes()
