"""The office benchmark model: what one module holds and what an n x n x n block adds up to.

    python bench/office.py                 # module breakdown and the totals for n = 33
    python bench/office.py -n 7 --npz office7.npz --camera corridor.json
                                           # also write office-flat:7 as arrays, and a camera

The `.npz` (positions, indices, material_ids, colors) is what `hiviz render` reads back and what
peer renderers without instancing are given; the camera JSON is schema version 1 (DESIGN.md).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from renderer.scenes import save_npz_scene
from renderer.scenes.office import (
    MODULE_HEIGHT,
    MODULE_SIZE,
    build_office_module,
    corridor_camera,
    office_flat_scene,
    office_scene,
    walkthrough_path,
)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("-n", type=int, default=33, help="block size: n x n x n modules")
    parser.add_argument("--npz", type=Path, help="write office-flat:n as a .npz of arrays")
    parser.add_argument("--camera", type=Path, help="write the corridor camera (one frame) JSON")
    parser.add_argument("--walkthrough", type=Path, help="write the walk-through camera path JSON")
    parser.add_argument("--frames", type=int, default=48, help="frames of the walk-through")
    args = parser.parse_args(argv)
    if args.n < 1:
        parser.error("-n must be >= 1")

    start = time.perf_counter()
    module = build_office_module()
    build_ms = (time.perf_counter() - start) * 1e3
    print(f"module: {MODULE_SIZE:g} x {MODULE_SIZE:g} m plan, {MODULE_HEIGHT:g} m tall; "
          f"{module.triangle_count} triangles, {len(module.positions)} vertices, "
          f"{len(module.parts)} parts (built in {build_ms:.0f} ms)")
    print(f"  {'part':<16}{'count':>7}{'triangles':>11}")
    for kind, (count, tris) in sorted(module.part_breakdown().items(), key=lambda kv: -kv[1][1]):
        print(f"  {kind:<16}{count:>7}{tris:>11}")

    scene = office_scene(args.n)
    proto_bytes = sum(a.nbytes for a in (module.positions, module.indices, module.material_ids))
    print(f"office:{args.n}: {scene.instance_count} instances, {scene.triangle_count:,} triangles; "
          f"arrays {(proto_bytes + scene.instance_transforms.nbytes) / 2**20:.1f} MiB "
          f"(flat would be {scene.triangle_count * 28 / 2**30:.1f} GiB)")
    lo, hi = scene.bounds()
    print(f"  bounds {lo.round(3).tolist()} .. {hi.round(3).tolist()}")

    if args.npz:
        flat = office_flat_scene(args.n)
        save_npz_scene(args.npz, flat)
        print(f"wrote {args.npz}: office-flat:{args.n}, {flat.triangle_count:,} triangles")
    if args.camera:
        args.camera.write_text(json.dumps(corridor_camera(args.n), indent=1))
        print(f"wrote {args.camera}")
    if args.walkthrough:
        args.walkthrough.write_text(json.dumps(walkthrough_path(args.n, args.frames), indent=1))
        print(f"wrote {args.walkthrough}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
