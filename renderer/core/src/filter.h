// Filtering coverage masks into pixels (seed, "Hierarchical Polygon Tiling with Coverage Masks",
// 3, 4.4 and 9): the A-buffer box filter (bit count x color) and a one-pixel-radius cosine hump
// over 3 x 3 pixels by table-driven convolution, one table lookup per non-zero byte of a
// pixel's mask (the byte's 8 samples' weights towards all 9 neighbours at once).
//
// The samples are the jittered 8 x 8 positions of sampling.h (several patterns chosen by the
// global pixel, so a window depends on global coordinates only). Accumulation is in integers
// (colors in units of 2^-16, kernel weights in units of 2^-12): sums do not depend on the order
// in which polygons or pyramid cells arrive, so a window's pixels equal the full frame's bit for
// bit even where the cosine kernel reaches across the window's edge into its one-pixel apron.
#pragma once

#include <cstddef>
#include <cstdint>
#include <vector>

#include "coverage_masks.h"
#include "sampling.h"

namespace hiviz {

enum class FilterKind { Box, Cosine };

constexpr int kColorBits = 16;
constexpr int64_t kColorOne = int64_t(1) << kColorBits;
constexpr float kMaxFilteredColor = 256.f;  // 64 x 256 x kColorOne = 2^30: a box sum fits 32 bits

struct QuantColor {
    int64_t c[4];  // premultiplied r, g, b, a in units of 2^-16
};
QuantColor quantize_color(float r, float g, float b, float a);

// The samples of each jitter pattern ranked by distance to the pixel center (ids and depth of a
// pixel come from its nearest covered sample to the center).
struct CenterOrder {
    uint8_t order[kJitterPatterns][64];   // sample index by rank
    uint8_t rank[kJitterPatterns][64];    // rank by sample index
    Mask64 closer[kJitterPatterns][65];   // samples ranked below r
};
const CenterOrder& center_order();
// Builds the cosine-hump and center-order tables now, not on first use (build_mask_tables'
// reason); how many of the two this process has built so far.
void build_filter_tables();
int filter_tables_built();

class FilterBuffer {
public:
    // The buffer covers pixels [x0, x0 + w) x [y0, y0 + h) (global): the window, plus a
    // one-pixel apron for the cosine kernel.
    void reset(FilterKind kind, int x0, int y0, int w, int h);
    FilterKind kind() const { return m_kind; }

    // Samples `mask` of pixel (px, py) show `color`.
    void add(int px, int py, Mask64 mask, const QuantColor& color) {
        if (!mask) return;
        if (m_kind == FilterKind::Box) {
            int32_t* a = &m_box[4 * index(px, py)];
            const int32_t n = __builtin_popcountll(mask);
            for (int k = 0; k < 4; ++k) a[k] += n * int32_t(color.c[k]);
            return;
        }
        add_cosine(px, py, mask, color);
    }

    // The pixels [wx0, wx0 + ww) x [wy0, wy0 + wh) (global) into `rgba` (4 floats a pixel, rows
    // `stride` pixels apart).
    void resolve(int wx0, int wy0, int ww, int wh, float* rgba, size_t stride) const;

private:
    size_t index(int px, int py) const { return size_t(py - m_y0) * m_w + size_t(px - m_x0); }
    void add_cosine(int px, int py, Mask64 mask, const QuantColor& color);

    FilterKind m_kind = FilterKind::Box;
    int m_x0 = 0, m_y0 = 0, m_w = 0, m_h = 0;
    // 4 sums a pixel. A box sum is at most 64 samples x kMaxFilteredColor x kColorOne (2^30,
    // the caller keeps colors within it): 32 bits, half the memory to clear and read; the cosine
    // kernel's weighted sums need 64.
    std::vector<int32_t> m_box;
    std::vector<int64_t> m_acc;
};

}  // namespace hiviz
