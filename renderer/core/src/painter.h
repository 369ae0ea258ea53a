// The painter's algorithm on the jittered sample grid: the benchmark baseline of the tiling
// paper's section 9 (Figure 5: "painter's algorithm on the same grid").
//
// Every front-facing primitive in the window's frustum is clipped, projected and snapped exactly
// as `zbuffer` does it (geometry.h), sorted back to front, and scan converted (raster.h) over the
// same samples (sampling.h) in that order, each write overwriting the sample with no depth test.
// The samples are then box filtered into pixels as `zbuffer` resolves them.
//
// Order: primitives by their farthest clipped vertex (smallest w = 1/d), farthest first; ties by
// their nearest vertex, then by the larger (instance, primitive) id first, so that of two
// coplanar fragments the smaller id is painted last and wins, as the z-buffer's tie rule says.
// That order is exact when no two primitives that overlap on screen have interleaved depth
// ranges, e.g. the color cube's squares: they are front faces of one convex solid, which never
// overlap on screen at all, and the fill rule gives a shared edge's samples to one of them. It is
// NOT exact in general (cyclic overlaps, interpenetration, a large polygon whose far vertex lies
// behind a small one it occludes): a correct painter needs Newell's tests and splitting, or a BSP
// order as `tiling` builds (bsp.h). Outputs: `Z` and ids of a pixel's nearest sample, as zbuffer.
#pragma once

#include "render.h"

namespace hiviz {

// Renders `window` of `camera`'s frame; throws std::invalid_argument on bad input.
// Work image "polygon": samples written per pixel (painter's depth complexity); stats count
// primitives in the frustum, front facing and drawn (prims_tiled), and samples written.
RenderResult render_painter(const Scene& scene, Camera camera, const Window& window, const RenderOptions& options);

}  // namespace hiviz
