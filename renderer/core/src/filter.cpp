// Box and cosine-hump filtering of coverage masks (4.4, 9) and the center order of samples.
#include "filter.h"

#include <algorithm>
#include <atomic>
#include <cmath>
#include <memory>

namespace hiviz {

namespace {

constexpr int kWeightBits = 12;

// weights[pattern][byte][value][neighbour]: the summed kernel weights of the samples of byte
// `byte` (row j = byte of the 8 x 8 grid) set in `value`, towards neighbour (dx, dy) at
// index (dy + 1) * 3 + (dx + 1); and the weights of a whole pixel.
struct CosineTables {
    int32_t weights[kJitterPatterns][8][256][9];
    int32_t full[kJitterPatterns][9];
};

// The cosine hump of one-pixel radius: (1 + cos(pi r)) / 2 for r < 1 (seed 4.4, 9).
double hump(double r) { return r < 1 ? 0.5 * (1 + std::cos(M_PI * r)) : 0.0; }

std::atomic<int> g_tables_built{0};

const CosineTables& cosine_tables() {
    static const std::unique_ptr<CosineTables> t = [] {
        ++g_tables_built;
        auto t = std::make_unique<CosineTables>();
        const SamplePattern sp(kCellSide);
        for (int p = 0; p < kJitterPatterns; ++p) {
            int32_t sample_w[64][9];
            for (int k = 0; k < 64; ++k) {
                const double sx = double(sp.ox[p][k]) / double(kSubpixel), sy = double(sp.oy[p][k]) / double(kSubpixel);
                for (int dy = -1; dy <= 1; ++dy)
                    for (int dx = -1; dx <= 1; ++dx) {
                        const double ex = sx - (dx + 0.5), ey = sy - (dy + 0.5);
                        sample_w[k][(dy + 1) * 3 + dx + 1] = int32_t(std::lround(hump(std::sqrt(ex * ex + ey * ey)) * (1 << kWeightBits)));
                    }
            }
            for (int n = 0; n < 9; ++n) {
                t->full[p][n] = 0;
                for (int k = 0; k < 64; ++k) t->full[p][n] += sample_w[k][n];
            }
            for (int b = 0; b < 8; ++b)
                for (int v = 0; v < 256; ++v)
                    for (int n = 0; n < 9; ++n) {
                        int32_t s = 0;
                        for (int i = 0; i < 8; ++i)
                            if (v & (1 << i)) s += sample_w[b * 8 + i][n];
                        t->weights[p][b][v][n] = s;
                    }
        }
        return t;
    }();
    return *t;
}

}  // namespace

QuantColor quantize_color(float r, float g, float b, float a) {
    auto q = [](float v) { return int64_t(std::llround(double(v) * double(kColorOne))); };
    return {{q(r), q(g), q(b), q(a)}};
}

const CenterOrder& center_order() {
    static const std::unique_ptr<CenterOrder> t = [] {
        ++g_tables_built;
        auto t = std::make_unique<CenterOrder>();
        const SamplePattern sp(kCellSide);
        for (int p = 0; p < kJitterPatterns; ++p) {
            int idx[64];
            for (int k = 0; k < 64; ++k) idx[k] = k;
            auto d2 = [&](int k) {
                const int dx = int(sp.ox[p][k]) - int(kSubpixel / 2), dy = int(sp.oy[p][k]) - int(kSubpixel / 2);
                return dx * dx + dy * dy;
            };
            std::stable_sort(idx, idx + 64, [&](int a, int b) { return d2(a) < d2(b); });
            Mask64 m = 0;
            for (int r = 0; r < 64; ++r) {
                t->order[p][r] = uint8_t(idx[r]);
                t->rank[p][idx[r]] = uint8_t(r);
                t->closer[p][r] = m;
                m |= Mask64(1) << idx[r];
            }
            t->closer[p][64] = m;
        }
        return t;
    }();
    return *t;
}

void build_filter_tables() {
    cosine_tables();
    center_order();
}

int filter_tables_built() { return g_tables_built.load(); }

void FilterBuffer::reset(FilterKind kind, int x0, int y0, int w, int h) {
    m_kind = kind;
    m_x0 = x0; m_y0 = y0; m_w = w; m_h = h;
    const size_t n = size_t(w) * h * 4;
    if (kind == FilterKind::Box) {
        m_box.assign(n, 0);
        m_acc.clear();
    } else {
        m_acc.assign(n, 0);
        m_box.clear();
    }
    if (kind == FilterKind::Cosine) cosine_tables();  // built before the clock of a render starts mattering
}

void FilterBuffer::add_cosine(int px, int py, Mask64 mask, const QuantColor& color) {
    const CosineTables& t = cosine_tables();
    const int p = jitter_pattern(px, py);
    int32_t w[9] = {0, 0, 0, 0, 0, 0, 0, 0, 0};
    if (mask == kAllOnes) {
        for (int n = 0; n < 9; ++n) w[n] = t.full[p][n];
    } else {
        for (int b = 0; b < 8; ++b) {
            const unsigned v = unsigned(mask >> (8 * b)) & 0xFF;
            if (!v) continue;  // one lookup per non-zero byte (seed 9)
            const int32_t* row = t.weights[p][b][v];
            for (int n = 0; n < 9; ++n) w[n] += row[n];
        }
    }
    for (int dy = -1; dy <= 1; ++dy) {
        const int y = py + dy;
        if (y < m_y0 || y >= m_y0 + m_h) continue;
        for (int dx = -1; dx <= 1; ++dx) {
            const int x = px + dx;
            if (x < m_x0 || x >= m_x0 + m_w) continue;
            const int64_t wn = w[(dy + 1) * 3 + dx + 1];
            if (!wn) continue;
            int64_t* a = &m_acc[4 * index(x, y)];
            for (int k = 0; k < 4; ++k) a[k] += wn * color.c[k];
        }
    }
}

void FilterBuffer::resolve(int wx0, int wy0, int ww, int wh, float* rgba, size_t stride) const {
    if (m_kind == FilterKind::Box) {
        // 64 samples of weight kColorOne: a power of two, so the reciprocal is exact.
        constexpr double inv = 1.0 / (64.0 * double(kColorOne));
        for (int y = wy0; y < wy0 + wh; ++y)
            for (int x = wx0; x < wx0 + ww; ++x) {
                const int32_t* a = &m_box[4 * index(x, y)];
                float* o = rgba + 4 * (size_t(y - wy0) * stride + size_t(x - wx0));
                for (int k = 0; k < 4; ++k) o[k] = float(double(a[k]) * inv);
            }
        return;
    }
    const CosineTables& t = cosine_tables();
    for (int y = wy0; y < wy0 + wh; ++y)
        for (int x = wx0; x < wx0 + ww; ++x) {
            const int64_t* a = &m_acc[4 * index(x, y)];
            // The kernel's total weight at this pixel: every sample of the 3 x 3 neighbourhood.
            int64_t total = 0;
            for (int dy = -1; dy <= 1; ++dy)
                for (int dx = -1; dx <= 1; ++dx)
                    total += t.full[jitter_pattern(x - dx, y - dy)][(dy + 1) * 3 + dx + 1];
            const double norm = double(total) * double(kColorOne);
            float* o = rgba + 4 * (size_t(y - wy0) * stride + size_t(x - wx0));
            for (int k = 0; k < 4; ++k) o[k] = float(double(a[k]) / norm);
        }
}

}  // namespace hiviz
