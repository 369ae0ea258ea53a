"""Image files of a render, through OpenEXR and OpenImageIO: the frame EXR, previews, work images.

The frame EXR has two parts (OpenEXR multi-part, OIIO subimages), RGBA + Z and the ids, as
compositors expect them. Parts:
- part 0, named "rgba": R, G, B, A (linear, premultiplied; half by default) and Z (float,
  distance along the view axis, +inf where nothing was hit);
- part 1, named "id": id.prim and id.instance (uint32, 0xFFFFFFFF where nothing was hit).
Compositors (Nuke, Blender) read multi-part EXRs; `read_exr` returns the channels of all parts.

EXRs are written with the OpenEXR library's own binding, one numpy array per channel in its
stored type: OIIO's Python binding takes one buffer type per write, so a part of half and float
channels costs a per-channel conversion pass that doubled the write time (98 ms against 47 ms of
CPU for a 512 x 512 frame EXR, same zip compression, same pixels), and it would convert integer
ids as normalized values. PNGs and all reading go through OIIO.

Every write goes to a temporary name in the target's folder and is renamed over the target, so a
reader never sees a half-written file (the farm may run a task twice, DESIGN.md "Jobs").
"""

from __future__ import annotations

import contextlib
import os
import sys
import uuid
from collections.abc import Iterator, Mapping
from pathlib import Path

import numpy as np
import OpenEXR
import OpenImageIO as oiio

from renderer.render import NO_HIT  # noqa: F401  (ids where nothing was hit; tests read it here)

# Work PNGs map a count c to intensity log(1 + c) / log(1 + WORK_PNG_VMAX): with 255, each eighth
# of full scale is a doubling (log2(1 + c) / 8), 255 traversals or more are white, and both the
# seed's hzb total (2.96, grey 0.25) and its naive depth complexity (83.7, grey 0.8) are legible.
# Fixed, so the images of all frames and all runs are comparable.
WORK_PNG_VMAX = 255.0
# zip: lossless and good on id and count channels; read by every compositor. On a 512 x 512 frame
# (office, 16 samples) no compression writes 4x the bytes (5.3 MB) for 35 ms less CPU, rle 2.5x
# the bytes, piz and zips are slower for larger files.
EXR_COMPRESSION = OpenEXR.ZIP_COMPRESSION
# Encode in the calling thread: farm workers already keep every core busy with windows, and a
# forked work horse must not inherit a thread pool whose threads did not survive the fork.
EXR_THREADS = 0
# PNG rows unfiltered, deflated at level 2. Measured on a rendered 512 x 512 office frame: libpng's
# adaptive filtering (tries five filters per row) took 2.4x the CPU of no filter (14.4 against
# 5.9 ms for the preview) for a preview 6 % *larger* at these settings, a work PNG 10 % smaller;
# level 6 (libpng's default) took 1.7x as long as level 1 for files 2 % smaller.
PNG_COMPRESSION_LEVEL = 2
PNG_FILTER_NONE = 8  # libpng's PNG_FILTER_NONE, for OIIO's "png:filter"
RGBA_PART, ID_PART = "rgba", "id"

_FORMATS = {"half": np.float16, "float": np.float32}
_NUMPY_OF = {
    "half": np.float16,
    "float": np.float32,
    "uint": np.uint32,
    "uint8": np.uint8,
    "uint16": np.uint16,
    "int": np.int32,
    "double": np.float64,
}


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """A temporary path beside `path` (same extension, so format detection works), renamed over
    `path` when the block succeeds and removed when it fails. Parent folders are created."""
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    temporary = target.with_name(f".{target.stem}.{uuid.uuid4().hex[:12]}.tmp{target.suffix}")
    try:
        yield temporary
        os.replace(temporary, target)
    finally:
        temporary.unlink(missing_ok=True)


def _write_png(path: str | os.PathLike, pixels: np.ndarray, names: tuple[str, ...]) -> None:
    """An 8-bit PNG of (h, w, channels) uint8 `pixels`, atomically."""
    height, width = pixels.shape[:2]
    spec = oiio.ImageSpec(width, height, len(names), oiio.UINT8)
    spec.channelnames = names
    spec.attribute("png:compressionLevel", PNG_COMPRESSION_LEVEL)
    spec.attribute("png:filter", PNG_FILTER_NONE)
    with atomic_path(path) as temporary:
        out = oiio.ImageOutput.create(str(temporary))
        if out is None:
            raise OSError(f"cannot write {path}: {oiio.geterror()}")
        try:
            ok = out.open(str(temporary), spec) and out.write_image(np.ascontiguousarray(pixels))
            if not ok:
                raise OSError(f"cannot write {path}: {out.geterror()}")
        finally:
            closed = out.close()  # the last rows reach the disk here, or fail to
        if not closed:
            raise OSError(f"cannot write {path}: {out.geterror() or 'closing the file failed'}")
        _check_whole(temporary, path)


def _exr_header(extra: Mapping[str, str | int | float] | None = None) -> dict:
    return {"compression": EXR_COMPRESSION, "type": OpenEXR.scanlineimage, **dict(extra or {})}


def _write_exr_parts(path: str | os.PathLike, parts: list[OpenEXR.Part]) -> None:
    """Write one EXR of one or more parts, atomically. Channel arrays must be C-contiguous: the
    binding reads them as packed rows whatever their strides."""
    with atomic_path(path) as temporary:
        with OpenEXR.File(parts, num_threads=EXR_THREADS) as exr:
            exr.write(str(temporary))
        _check_whole(temporary, path)


def _check_whole(temporary: Path, shown: str | os.PathLike) -> None:
    """OSError unless every part of an image just written reads back to its last row, so that
    a truncated file is never renamed into place. A write that runs out of disk space can fail
    silently in the libraries: OpenEXR flushes its last buffered bytes in a destructor that
    cannot report, and the file lost its tail (found by the reliability helper: a full disk
    left a "finished" job with a frame whose id part was garbage). The tail is what goes
    missing, and a scanline file ends with its last rows: reading the last row of each part
    finds it (a PNG is decoded whole to get there)."""
    inp = oiio.ImageInput.open(str(temporary))
    if inp is None:
        raise OSError(f"cannot write {shown}: what was written does not read back ({oiio.geterror()})")
    try:
        subimage = 0
        while inp.seek_subimage(subimage, 0):
            spec = inp.spec()
            if inp.read_scanline(spec.y + spec.height - 1, spec.z, oiio.FLOAT) is None:
                raise OSError(f"cannot write {shown}: what was written is incomplete ({inp.geterror()}); "
                              "is the disk full?")
            subimage += 1
    finally:
        inp.close()


def _channel(array: np.ndarray, dtype) -> np.ndarray:
    return np.ascontiguousarray(array, dtype=dtype)


def _image(array, name: str, shape: tuple[int, ...] | None = None, dtype=None) -> np.ndarray:
    array = np.asarray(array)
    if shape is not None and array.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {array.shape}")
    if dtype is not None and array.dtype != dtype:
        raise ValueError(f"{name} must be {np.dtype(dtype).name}, got {array.dtype.name}")
    return array


def write_exr(
    path,
    rgba,
    z,
    prim_id,
    instance_id,
    *,
    color: str = "half",
    metadata: Mapping[str, str | int | float] | None = None,
) -> None:
    """The frame EXR: RGBA + Z in part "rgba", uint ids in part "id" (see the module docstring).

    `rgba` (h, w, 4) linear premultiplied, `z` (h, w), ids (h, w) uint32. `color` is "half" or
    "float" for R, G, B, A; Z is always float. `metadata` goes into part 0's header.
    """
    if color not in _FORMATS:
        raise ValueError(f"color must be one of {sorted(_FORMATS)}, got {color!r}")
    rgba = _image(rgba, "rgba")
    if rgba.ndim != 3 or rgba.shape[2] != 4:
        raise ValueError(f"rgba must have shape (height, width, 4), got {rgba.shape}")
    height, width = rgba.shape[:2]
    z = _image(z, "z", (height, width))
    prim_id = _image(prim_id, "prim_id", (height, width), np.uint32)
    instance_id = _image(instance_id, "instance_id", (height, width), np.uint32)

    # One pass from interleaved (h, w, 4) to four packed channel planes in the stored type.
    # Through float32 first, as the values were always converted, so float64 input rounds alike.
    planes = _channel(np.moveaxis(rgba.astype(np.float32, copy=False), 2, 0), _FORMATS[color])
    color_channels = {name: planes[i] for i, name in enumerate("RGBA")}
    color_channels["Z"] = _channel(z, np.float32)
    ids = {"id.prim": _channel(prim_id, np.uint32), "id.instance": _channel(instance_id, np.uint32)}
    _write_exr_parts(
        path,
        [
            OpenEXR.Part(_exr_header(metadata), color_channels, name=RGBA_PART),
            OpenEXR.Part(_exr_header(), ids, name=ID_PART),
        ],
    )


def read_exr(path) -> dict[str, np.ndarray]:
    """Every channel of every part of an EXR, by channel name, as (h, w) arrays of the stored type
    (float16 for half, float32, uint32). A name repeated in a later part is prefixed `part.`."""
    inp = oiio.ImageInput.open(str(path))
    if inp is None:
        raise OSError(f"cannot read {path}: {oiio.geterror()}")
    channels: dict[str, np.ndarray] = {}
    try:
        subimage = 0
        while inp.seek_subimage(subimage, 0):
            spec = inp.spec()
            formats = spec.channelformats or (spec.format,) * spec.nchannels
            part = spec.getattribute("oiio:subimagename") or str(subimage)
            for index, (name, fmt) in enumerate(zip(spec.channelnames, formats, strict=True)):
                pixels = inp.read_image(subimage, 0, index, index + 1, fmt)
                if pixels is None:
                    raise OSError(f"cannot read {path}: {inp.geterror()}")
                key = name if name not in channels else f"{part}.{name}"
                channels[key] = np.asarray(pixels, dtype=_NUMPY_OF[str(fmt)]).reshape(
                    spec.height, spec.width
                )
            subimage += 1
    finally:
        inp.close()
    return channels


def srgb_encode(linear: np.ndarray) -> np.ndarray:
    """The sRGB transfer function (IEC 61966-2-1) of linear values clipped to [0, 1]."""
    v = np.clip(linear, 0.0, 1.0)
    return np.where(v <= 0.0031308, 12.92 * v, 1.055 * np.power(v, 1 / 2.4) - 0.055)


def _srgb_decode(encoded: np.ndarray) -> np.ndarray:
    return np.where(encoded <= 0.04045, encoded / 12.92, ((encoded + 0.055) / 1.055) ** 2.4)


# The linear value at which each 8-bit sRGB code begins: code k covers encoded values from
# (k - 0.5) / 255. A search in this table is round(255 * srgb_encode(v)) without a power per pixel.
_SRGB8_THRESHOLDS = _srgb_decode((np.arange(1, 256) - 0.5) / 255.0)


def _srgb8_buckets() -> tuple[np.ndarray, np.ndarray]:
    """Tables that give srgb8 of a float32 from its top 16 bits (sign, exponent, 7 mantissa
    bits) and one comparison. Such a bucket spans at most 0.8 % of its value, less than the
    distance between two sRGB thresholds anywhere (0.89 % just below 1.0, the narrowest), so it
    holds at most one threshold: code = base[bucket] + (v >= step[bucket]). `step` is the smallest
    float32 at or above the bucket's threshold (the same comparison for float32 values), NaN
    where the bucket has none (v >= NaN is false). Exactly the search in _SRGB8_THRESHOLDS for
    every one of the 2^32 float32 values (checked once exhaustively; tests check the edges)."""
    bucket = np.arange(1 << 16, dtype=np.uint32) << 16
    first, last = bucket.view(np.float32), (bucket | 0xFFFF).view(np.float32)
    with np.errstate(invalid="ignore"):
        lo, hi = (
            np.searchsorted(_SRGB8_THRESHOLDS, v.astype(np.float64), side="right")
            for v in (first, last)
        )
    ordinary = ~np.isnan(first) & ~np.isnan(last)
    if np.any(hi[ordinary] - lo[ordinary] > 1):
        raise AssertionError("an sRGB bucket holds more than one threshold")
    has_step = ordinary & (hi == lo + 1)
    step = np.full(1 << 16, np.nan, dtype=np.float32)
    threshold = _SRGB8_THRESHOLDS[lo[has_step]]
    above = threshold.astype(np.float32)
    above = np.where(above < threshold, np.nextafter(above, np.float32(np.inf)), above)
    step[has_step] = above
    base = lo.astype(np.uint8)
    # The bucket of -inf also holds negative NaNs, which the search puts last (255) while -inf is
    # 0: base 255 plus (v >= -inf) wraps to 0 in uint8 for -inf alone.
    minus_inf = np.float32(-np.inf).view(np.uint32) >> 16
    base[minus_inf], step[minus_inf] = 255, -np.inf
    return base, step


_SRGB8_BASE, _SRGB8_STEP = _srgb8_buckets()
_HIGH_HALF = 1 if sys.byteorder == "little" else 0  # which uint16 of a float32 is its top half


def srgb8(linear: np.ndarray) -> np.ndarray:
    """8-bit sRGB codes of linear values (clipped to [0, 1]), rounded to nearest."""
    linear = np.asarray(linear)
    if linear.dtype != np.float32:
        return np.searchsorted(_SRGB8_THRESHOLDS, linear, side="right").astype(np.uint8)
    flat = np.ascontiguousarray(linear).reshape(-1)
    bucket = flat.view(np.uint16)[_HIGH_HALF::2]  # each value's top 16 bits, read in place
    codes = np.take(_SRGB8_BASE, bucket)
    codes += np.greater_equal(flat, np.take(_SRGB8_STEP, bucket))
    return codes.reshape(linear.shape)


def write_png_preview(path, rgba, background=(0.18, 0.18, 0.2)) -> None:
    """An 8-bit sRGB PNG of linear premultiplied `rgba` composited over a linear `background`."""
    rgba = _image(rgba, "rgba")
    if rgba.ndim != 3 or rgba.shape[2] != 4:
        raise ValueError(f"rgba must have shape (height, width, 4), got {rgba.shape}")
    rgba = rgba.astype(np.float32, copy=False)
    background = np.asarray(background, dtype=np.float32)
    # rgb + (1 - alpha) * background, one channel at a time: scalar products are 2.5x faster
    # than broadcasting an (h, w, 1) by a (3,), for the same float32 results.
    transparency = np.float32(1) - rgba[..., 3]
    over = np.empty(rgba.shape[:2] + (3,), dtype=np.float32)
    for channel in range(3):
        np.multiply(transparency, background[channel], out=over[..., channel])
        over[..., channel] += rgba[..., channel]
    _write_png(path, srgb8(over), ("R", "G", "B"))


def work_intensity(work: np.ndarray, vmax: float | None = None) -> np.ndarray:
    """Display intensity in [0, 1] of a per-pixel count image: log(1 + c) / log(1 + vmax)."""
    vmax = WORK_PNG_VMAX if vmax is None else float(vmax)
    if not vmax > 0:
        raise ValueError(f"vmax must be > 0, got {vmax}")
    intensity = np.array(work, dtype=np.float64)  # our own copy: the steps below work in place
    np.maximum(intensity, 0.0, out=intensity)
    np.log1p(intensity, out=intensity)
    intensity /= np.log1p(vmax)
    return intensity


def write_work_png(path, work, vmax: float | None = None) -> None:
    """An 8-bit grey PNG of a depth-complexity image in the seed's log scale (Figure 8): see
    `work_intensity`; the default vmax is WORK_PNG_VMAX for every frame."""
    work = _image(work, "work")
    if work.ndim != 2:
        raise ValueError(f"work must have shape (height, width), got {work.shape}")
    grey = work_intensity(work, vmax)
    np.clip(grey, 0.0, 1.0, out=grey)  # to 8 bits, in place on the fresh intensity image
    grey *= 255.0
    np.round(grey, out=grey)
    _write_png(path, grey.astype(np.uint8)[..., None], ("Y",))


def write_work_exr(path, images: Mapping[str, np.ndarray]) -> None:
    """Raw work images (per-pixel counts) as float channels named by the mapping's keys."""
    if not images:
        raise ValueError("no work images to write")
    names = tuple(images)
    arrays = [_image(images[name], f"work image {name!r}") for name in names]
    shape = arrays[0].shape
    if len(shape) != 2 or any(a.shape != shape for a in arrays):
        raise ValueError(
            f"work images must share one (height, width) shape, got {[a.shape for a in arrays]}"
        )
    channels = {name: _channel(a, np.float32) for name, a in zip(names, arrays, strict=True)}
    _write_exr_parts(path, [OpenEXR.Part(_exr_header(), channels)])
