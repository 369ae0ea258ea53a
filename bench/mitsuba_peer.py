"""Peer measurement: Mitsuba 3 (llvm_ad_rgb) depth-only render of the same flat scene and camera.

Run as a child of bench/run_core.py (it sets DRJIT_LIBLLVM_PATH); prints one JSON line.
Usage: python bench/mitsuba_peer.py SCENE_SPEC SIZE SPP
"""

from __future__ import annotations

import json
import sys
import time

import numpy as np


def main() -> None:
    spec, size, spp = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
    import mitsuba as mi

    mi.set_variant("llvm_ad_rgb")
    from renderer.camera_path import camera_at, parse_camera_path
    from renderer.scenes import load_scene_spec
    from renderer.scenes.office import corridor_camera

    scene = load_scene_spec(spec)
    n = int(spec.split(":")[1])
    cam = camera_at(parse_camera_path(corridor_camera(n)), 0, size, size)
    proto = scene.prototypes[0]
    mesh = mi.Mesh("office", vertex_count=len(proto.positions), face_count=len(proto.indices),
                   has_vertex_normals=False, has_vertex_texcoords=False)
    params = mi.traverse(mesh)
    params["vertex_positions"] = mi.Float(proto.positions.reshape(-1).astype(np.float32))
    params["faces"] = mi.UInt32(proto.indices.reshape(-1).astype(np.uint32))
    params.update()
    eye = np.array(cam.position)
    forward = -np.array(cam.rotation)[:, 2]
    up = np.array(cam.rotation)[:, 1]
    scene_mi = mi.load_dict({
        "type": "scene", "integrator": {"type": "depth"}, "office": mesh,
        "sensor": {"type": "perspective", "fov": cam.fov_y, "fov_axis": "y",
                   "near_clip": cam.near, "far_clip": cam.far,
                   "to_world": mi.ScalarTransform4f().look_at(origin=eye.tolist(), target=(eye + forward).tolist(),
                                                              up=up.tolist()),
                   # A box filter, as tiling's A-buffer and the supersampled z-buffers use (the
                   # default Gaussian splats each sample over several pixels).
                   "film": {"type": "hdrfilm", "width": size, "height": size, "pixel_format": "luminance",
                            "rfilter": {"type": "box"}},
                   "sampler": {"type": "independent", "sample_count": spp}},
    })
    img = mi.render(scene_mi, spp=spp)  # first call compiles the kernel
    mi.Float(np.asarray(img).ravel()).numpy()
    times = []
    for seed in range(5):
        t = time.perf_counter()
        img = mi.render(scene_mi, spp=spp, seed=seed + 1)
        np.asarray(img)  # force evaluation
        times.append((time.perf_counter() - t) * 1000)
    print(json.dumps({"ms": sorted(times)[len(times) // 2], "all_ms": times, "triangles": len(proto.indices),
                      "hit_fraction": float((np.asarray(img) > 0).mean())}))


if __name__ == "__main__":
    main()
