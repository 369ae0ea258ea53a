"""Image files of a render, through OpenImageIO: the frame EXR, previews, work images.

The frame EXR has two parts (OpenEXR multi-part, OIIO subimages), because one part cannot be
written with mixed float and integer channels from Python: OpenEXR itself allows HALF, FLOAT and
UINT channels side by side, but OIIO's Python binding takes one buffer type per write and
converts integers to floats (and back) as normalized values, so ids above 2^24 or stored as
floats would not survive. Parts:
- part 0, named "rgba": R, G, B, A (linear, premultiplied; half by default) and Z (float,
  distance along the view axis, +inf where nothing was hit);
- part 1, named "id": id.prim and id.instance (uint32, 0xFFFFFFFF where nothing was hit).
Compositors (Nuke, Blender) read multi-part EXRs; `read_exr` returns the channels of all parts.

Every write goes to a temporary name in the target's folder and is renamed over the target, so a
reader never sees a half-written file (the farm may run a task twice, DESIGN.md "Jobs").
"""

from __future__ import annotations

import contextlib
import os
import uuid
from collections.abc import Iterator, Mapping
from pathlib import Path

import numpy as np
import OpenImageIO as oiio

# Work PNGs map a count c to intensity log(1 + c) / log(1 + WORK_PNG_VMAX): with 255, each eighth
# of full scale is a doubling (log2(1 + c) / 8), 255 traversals or more are white, and both the
# seed's hzb total (2.96, grey 0.25) and its naive depth complexity (83.7, grey 0.8) are legible.
# Fixed, so the images of all frames and all runs are comparable.
WORK_PNG_VMAX = 255.0
EXR_COMPRESSION = "zip"  # lossless, and good on id and count channels
# Measured on rendered 512x512 previews: level 6 (libpng's default) takes 1.7x as long for files
# 2% smaller.
PNG_COMPRESSION_LEVEL = 1
RGBA_PART, ID_PART = "rgba", "id"
NO_HIT = np.uint32(0xFFFFFFFF)

_FORMATS = {"half": oiio.HALF, "float": oiio.FLOAT}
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


def _write_parts(path: str | os.PathLike, parts: list[tuple[oiio.ImageSpec, np.ndarray]]) -> None:
    """Write one image file of one or more parts (subimages), atomically."""
    with atomic_path(path) as temporary:
        out = oiio.ImageOutput.create(str(temporary))
        if out is None:
            raise OSError(f"cannot write {path}: {oiio.geterror()}")
        try:
            specs = tuple(spec for spec, _ in parts)
            ok = (
                out.open(str(temporary), specs)
                if len(parts) > 1
                else out.open(str(temporary), specs[0])
            )
            for index, (spec, pixels) in enumerate(parts):
                if ok and index > 0:
                    ok = out.open(str(temporary), spec, "AppendSubimage")
                ok = ok and out.write_image(np.ascontiguousarray(pixels))
            if not ok:
                raise OSError(f"cannot write {path}: {out.geterror()}")
        finally:
            out.close()


def _spec(
    width: int,
    height: int,
    names: tuple[str, ...],
    formats: tuple,
    part_name: str | None,
    compression: str | None = EXR_COMPRESSION,
) -> oiio.ImageSpec:
    spec = oiio.ImageSpec(width, height, len(names), formats[0])
    spec.channelnames = names
    if len(set(formats)) > 1:
        spec.channelformats = formats
    if part_name is not None:
        spec.attribute("oiio:subimagename", part_name)
    if compression is not None:
        spec.attribute("compression", compression)
    return spec


def _png_spec(width: int, height: int, names: tuple[str, ...]) -> oiio.ImageSpec:
    spec = _spec(width, height, names, (oiio.UINT8,), None, None)
    spec.attribute("png:compressionLevel", PNG_COMPRESSION_LEVEL)
    return spec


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

    color_spec = _spec(
        width, height, ("R", "G", "B", "A", "Z"), (_FORMATS[color],) * 4 + (oiio.FLOAT,), RGBA_PART
    )
    for name, value in (metadata or {}).items():
        color_spec.attribute(name, value)
    color_pixels = np.concatenate(
        [rgba.astype(np.float32), z.astype(np.float32)[..., None]], axis=2
    )
    id_spec = _spec(width, height, ("id.prim", "id.instance"), (oiio.UINT, oiio.UINT), ID_PART)
    id_pixels = np.stack([prim_id, instance_id], axis=2)
    _write_parts(path, [(color_spec, color_pixels), (id_spec, id_pixels)])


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


def srgb8(linear: np.ndarray) -> np.ndarray:
    """8-bit sRGB codes of linear values (clipped to [0, 1]), rounded to nearest."""
    return np.searchsorted(_SRGB8_THRESHOLDS, linear, side="right").astype(np.uint8)


def _to_uint8(values: np.ndarray) -> np.ndarray:
    return np.round(np.clip(values, 0.0, 1.0) * 255.0).astype(np.uint8)


def write_png_preview(path, rgba, background=(0.18, 0.18, 0.2)) -> None:
    """An 8-bit sRGB PNG of linear premultiplied `rgba` composited over a linear `background`."""
    rgba = _image(rgba, "rgba")
    if rgba.ndim != 3 or rgba.shape[2] != 4:
        raise ValueError(f"rgba must have shape (height, width, 4), got {rgba.shape}")
    rgba = rgba.astype(np.float32, copy=False)
    over = rgba[..., :3] + (1.0 - rgba[..., 3:4]) * np.asarray(background, dtype=np.float32)
    pixels = srgb8(over)
    height, width = pixels.shape[:2]
    _write_parts(path, [(_png_spec(width, height, ("R", "G", "B")), pixels)])


def work_intensity(work: np.ndarray, vmax: float | None = None) -> np.ndarray:
    """Display intensity in [0, 1] of a per-pixel count image: log(1 + c) / log(1 + vmax)."""
    vmax = WORK_PNG_VMAX if vmax is None else float(vmax)
    if not vmax > 0:
        raise ValueError(f"vmax must be > 0, got {vmax}")
    counts = np.maximum(np.asarray(work, dtype=np.float64), 0.0)
    return np.log1p(counts) / np.log1p(vmax)


def write_work_png(path, work, vmax: float | None = None) -> None:
    """An 8-bit grey PNG of a depth-complexity image in the seed's log scale (Figure 8): see
    `work_intensity`; the default vmax is WORK_PNG_VMAX for every frame."""
    work = _image(work, "work")
    if work.ndim != 2:
        raise ValueError(f"work must have shape (height, width), got {work.shape}")
    pixels = _to_uint8(work_intensity(work, vmax))
    height, width = pixels.shape
    _write_parts(path, [(_png_spec(width, height, ("Y",)), pixels[..., None])])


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
    pixels = np.stack([a.astype(np.float32) for a in arrays], axis=2)
    spec = _spec(shape[1], shape[0], names, (oiio.FLOAT,) * len(names), None)
    _write_parts(path, [(spec, pixels)])
