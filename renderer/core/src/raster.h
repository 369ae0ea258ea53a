// Scan conversion of a screen-space triangle over a window's samples.
//
// Fill rule: vertices are snapped to a fixed-point grid (kSubpixel units per pixel) and edge
// functions are exact 64-bit integers, so two triangles sharing an edge see exactly opposite
// values on it. A sample on an edge belongs to the triangle whose interior lies on the side of
// the perturbation direction (+x, then +y): with E_ab(p) = dx (py - ay) - dy (px - ax), the edge
// owns its points when dy < 0, or dy == 0 and dx > 0 (the top-left rule in this orientation).
// Shared edges therefore have neither cracks nor double hits; shared vertices go to one triangle.
//
// Depth w = 1/d is affine in screen space; it is evaluated per sample from the triangle's plane
// at the sample's global position, never stepped incrementally, so the value does not depend on
// where a window starts.
#pragma once

#include <algorithm>
#include <cstdint>
#include <utility>

#include "sampling.h"

namespace hiviz {

struct ScreenVertex {
    int64_t X, Y;  // fixed point, global raster space
    double w;      // 1 / depth
};

// Inclusive rectangle of global sample coordinates (sample (gx, gy) lies in pixel (gx/s, gy/s)).
struct SampleRect {
    int x0, y0, x1, y1;
    bool empty() const { return x1 < x0 || y1 < y0; }
};

inline int64_t floor_div(int64_t a, int64_t b) { return a >= 0 ? a / b : -((-a + b - 1) / b); }

// The samples whose sub-cells meet the fixed-point box [minX, maxX] x [minY, maxY].
inline SampleRect sample_rect_of(int64_t minX, int64_t minY, int64_t maxX, int64_t maxY, int s) {
    const int64_t cell = kSubpixel / s;
    auto clampi = [](int64_t v) { return int(v < -(1 << 30) ? -(1 << 30) : (v > (1 << 30) ? (1 << 30) : v)); };
    return {clampi(floor_div(minX, cell)), clampi(floor_div(minY, cell)), clampi(floor_div(maxX, cell)),
            clampi(floor_div(maxY, cell))};
}

inline SampleRect intersect(const SampleRect& a, const SampleRect& b) {
    return {a.x0 > b.x0 ? a.x0 : b.x0, a.y0 > b.y0 ? a.y0 : b.y0, a.x1 < b.x1 ? a.x1 : b.x1, a.y1 < b.y1 ? a.y1 : b.y1};
}

// The fill rule: an edge p -> q (d = q - p) owns the samples on it when it runs up the screen,
// or exactly right; a shared edge runs both ways, so exactly one of its triangles owns them.
inline bool edge_owns(int64_t dx, int64_t dy) { return dy < 0 || (dy == 0 && dx > 0); }

// Depth w = a.w + A (x - ax) + B (y - ay) over the triangle a, b, c, x and y in pixels, after the
// swap to positive area that raster_triangle makes: the one definition every algorithm's
// samples take their depth from (tiling too, so its depths are the z-buffer's very values).
struct DepthPlane {
    double aw = 0, A = 0, B = 0, ax = 0, ay = 0;

    static DepthPlane of(ScreenVertex a, ScreenVertex b, ScreenVertex c) {
        const int64_t ar = (b.X - a.X) * (c.Y - a.Y) - (b.Y - a.Y) * (c.X - a.X);
        if (ar < 0) std::swap(b, c);
        const double inv_unit = 1.0 / double(kSubpixel);
        const double dx1 = double(b.X - a.X) * inv_unit, dy1 = double(b.Y - a.Y) * inv_unit;
        const double dx2 = double(c.X - a.X) * inv_unit, dy2 = double(c.Y - a.Y) * inv_unit;
        const double det = dx1 * dy2 - dx2 * dy1;  // the doubled area
        const double dw1 = b.w - a.w, dw2 = c.w - a.w;
        DepthPlane d;
        d.A = det == 0 ? 0 : (dw1 * dy2 - dw2 * dy1) / det;  // det == 0: a clipped sliver
        d.B = det == 0 ? 0 : (dx1 * dw2 - dx2 * dw1) / det;
        d.aw = a.w;
        d.ax = double(a.X) * inv_unit;
        d.ay = double(a.Y) * inv_unit;
        return d;
    }
    float w_at(int64_t SX, int64_t SY) const {
        const double inv_unit = 1.0 / double(kSubpixel);
        return float(aw + A * (double(SX) * inv_unit - ax) + B * (double(SY) * inv_unit - ay));
    }
};

// Calls visit(gx, gy, w) for every sample of `clip` inside triangle (a, b, c), in row order;
// stops and returns true as soon as visit returns true. `inclusive` counts samples on every
// edge as inside (for conservative tests of cube faces, not for drawing).
template <class Visit>
bool raster_triangle(ScreenVertex a, ScreenVertex b, ScreenVertex c, const SamplePattern& pattern,
                     const SampleRect& clip, bool inclusive, Visit&& visit) {
    int64_t area = (b.X - a.X) * (c.Y - a.Y) - (b.Y - a.Y) * (c.X - a.X);
    if (area == 0) return false;  // degenerate: covers no sample
    if (area < 0) { ScreenVertex t = b; b = c; c = t; area = -area; }
    const int s = pattern.s;
    SampleRect r = intersect(sample_rect_of(std::min({a.X, b.X, c.X}), std::min({a.Y, b.Y, c.Y}),
                                            std::max({a.X, b.X, c.X}), std::max({a.Y, b.Y, c.Y}), s),
                             clip);
    if (r.empty()) return false;

    // Edge functions E(p) = dx (py - y0) - dy (px - x0) for edges ab, bc, ca.
    const ScreenVertex* v[3] = {&a, &b, &c};
    int64_t ex[3], ey[3], edx[3], edy[3], bias[3];
    for (int e = 0; e < 3; ++e) {
        const ScreenVertex& p = *v[e];
        const ScreenVertex& q = *v[(e + 1) % 3];
        ex[e] = p.X; ey[e] = p.Y;
        edx[e] = q.X - p.X; edy[e] = q.Y - p.Y;
        const bool owns = edge_owns(edx[e], edy[e]);
        bias[e] = (inclusive || owns) ? 0 : -1;
    }
    const DepthPlane d = DepthPlane::of(a, b, c);  // area > 0 was checked above
    const double inv_unit = 1.0 / double(kSubpixel);

    if (s == 1) {
        // Point sampling: pixel centers; edge functions stepped exactly in integers along x.
        for (int gy = r.y0; gy <= r.y1; ++gy) {
            const int64_t SY = int64_t(gy) * kSubpixel + kSubpixel / 2;
            const int64_t SX0 = int64_t(r.x0) * kSubpixel + kSubpixel / 2;
            int64_t E[3];
            for (int e = 0; e < 3; ++e) E[e] = edx[e] * (SY - ey[e]) - edy[e] * (SX0 - ex[e]) + bias[e];
            const double row_w = d.B * (double(SY) * inv_unit - d.ay);  // d.w_at, the row's term once
            for (int gx = r.x0; gx <= r.x1; ++gx) {
                if ((E[0] | E[1] | E[2]) >= 0) {
                    const double x = double(int64_t(gx) * kSubpixel + kSubpixel / 2) * inv_unit;
                    const float w = float(d.aw + d.A * (x - d.ax) + row_w);
                    if (visit(gx, gy, w)) return true;
                }
                for (int e = 0; e < 3; ++e) E[e] -= edy[e] * kSubpixel;
            }
        }
        return false;
    }
    // Supersampling: each sample has its own jittered position inside its pixel.
    const int shift = __builtin_ctz(unsigned(s));
    for (int gy = r.y0; gy <= r.y1; ++gy) {
        const int py = gy >> shift, j = gy & (s - 1);
        int last_px = 0x7FFFFFFF, pat = 0;
        for (int gx = r.x0; gx <= r.x1; ++gx) {
            const int px = gx >> shift, i = gx & (s - 1);
            if (px != last_px) { pat = jitter_pattern(px, py); last_px = px; }
            const int k = j * s + i;
            const int64_t SX = int64_t(px) * kSubpixel + pattern.ox[pat][k];
            const int64_t SY = int64_t(py) * kSubpixel + pattern.oy[pat][k];
            bool inside = true;
            for (int e = 0; e < 3 && inside; ++e) inside = edx[e] * (SY - ey[e]) - edy[e] * (SX - ex[e]) + bias[e] >= 0;
            if (!inside) continue;
            if (visit(gx, gy, d.w_at(SX, SY))) return true;
        }
    }
    return false;
}

}  // namespace hiviz
