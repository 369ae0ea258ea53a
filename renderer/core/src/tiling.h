// Hierarchical polygon tiling with coverage masks: the `tiling` algorithm.
//
// This work is based on: N. Greene, "Hierarchical Polygon Tiling with Coverage Masks" (the
// seed's second paper): LISTING 1 (tile_poly), 4.3 (bounding-box test; placement at the
// polygon's own size instead of the smallest enclosing cell, ARCHITECTURE.md), 4.4 / 9 (filtering), 4.5 (point sampling), 5.2 (octree cubes culled by tiling their
// silhouettes), 6.1 (lazy z-buffering where strict order is impossible).
//
// Same conventions as camera.h and raster.h: global fixed-point raster space, edge functions
// and the fill rule of raster.h, the sample positions of sampling.h. With `exact_masks` (the
// default) the samples a polygon covers are exactly those the z-buffer's rasterizer finds, so a
// box-filtered 64-sample image matches `zbuffer` at 64 samples up to color quantization (2^-16)
// and a point-sampled one matches `zbuffer` at 1 sample; with table masks (the paper's method)
// samples within the table's quantization of an edge may differ.
//
// Samples: 64 (8 x 8 jittered samples per pixel, filtered with the box or cosine-hump filter)
// or 1 (the point-sampled variant: level-0 masks are 8 x 8 blocks of pixels).
#pragma once

#include "render.h"

namespace hiviz {

// Renders `window` of `camera`'s frame (camera prepared, window and options checked).
void render_tiling(const Scene& scene, const Camera& camera, const Window& window, const RenderOptions& options,
                   RenderResult& out, const ImageTarget* into = nullptr);

}  // namespace hiviz
