// The image-space z-pyramid (seed, "Hierarchical Z-Buffer Visibility", 2.2).
//
// Level 0 is the z-buffer of the window's sample grid; each coarser level holds, per cell, the
// farthest depth of its 2 x 2 children. Depth is stored as w = 1/d (nearer = larger), so
// "farthest" is the minimum. Levels are sized ceil(n / 2^l), so any window size works; a cell on
// the right or bottom edge simply has fewer children.
#pragma once

#include <cstdint>
#include <algorithm>
#include <vector>

namespace hiviz {

class ZPyramid {
public:
    void reset(int width, int height, float clear_w);

    float* zbuffer() { return m_levels[0].data(); }
    const float* zbuffer() const { return m_levels[0].data(); }
    int width() const { return m_w[0]; }
    int height() const { return m_h[0]; }
    int level_count() const { return int(m_levels.size()); }
    int level_width(int l) const { return m_w[l]; }
    const std::vector<uint32_t>& visits(int l) const { return m_visits[l]; }

    // After the z-buffer sample (x, y) moved nearer: carry the change to coarser levels, stopping
    // at the first level it does not change (seed 2.2, "Maintaining the z-pyramid").
    void propagate(int x, int y) {
        for (size_t l = 1; l < m_levels.size(); ++l) {
            x >>= 1;
            y >>= 1;
            float m = farthest_child(int(l), x, y);
            float& cell = m_levels[l][size_t(y) * m_w[l] + x];
            if (m == cell) return;
            cell = m;
        }
    }

    // Builds every coarser level from the z-buffer (after a pass that wrote it without propagating).
    void rebuild();

    // The fast test of seed 2.2 and 4.2: is any sample of the inclusive rectangle [x0, x1] x
    // [y0, y1] of level 0 possibly visible at depth `w_nearest`? Starts at the coarse cells that
    // cover the rectangle and descends where the test fails to prove it hidden. Each cell
    // consulted is counted (for the work images of seed 4.3) in `cells_visited` and `visits`.
    bool rect_visible(int x0, int y0, int x1, int y1, float w_nearest, uint64_t& cells_visited);

private:
    float farthest_child(int l, int x, int y) const {
        const std::vector<float>& c = m_levels[l - 1];
        const int cw = m_w[l - 1], ch = m_h[l - 1];
        const int cx = 2 * x, cy = 2 * y;
        const float* row = c.data() + size_t(cy) * cw;
        float m = row[cx];
        if (cx + 1 < cw) m = row[cx + 1] < m ? row[cx + 1] : m;
        if (cy + 1 < ch) {
            row += cw;
            m = row[cx] < m ? row[cx] : m;
            if (cx + 1 < cw) m = row[cx + 1] < m ? row[cx + 1] : m;
        }
        return m;
    }
    bool visible(int l, int cx, int cy, float w, uint64_t& cells);

    std::vector<std::vector<float>> m_levels;
    std::vector<std::vector<uint32_t>> m_visits;
    std::vector<int> m_w, m_h;
    int m_rx0 = 0, m_ry0 = 0, m_rx1 = 0, m_ry1 = 0;  // the rectangle under test
};

}  // namespace hiviz
