// z-pyramid maintenance and the hierarchical rectangle test (seed 2.2).
#include "zpyramid.h"

namespace hiviz {

void ZPyramid::reset(int width, int height, float clear_w) {
    m_w.clear();
    m_h.clear();
    int w = width, h = height;
    size_t l = 0;
    for (;; ++l) {
        m_w.push_back(w);
        m_h.push_back(h);
        if (w == 1 && h == 1) break;
        w = (w + 1) / 2;
        h = (h + 1) / 2;
    }
    m_levels.resize(m_w.size());
    m_visits.resize(m_w.size());
    for (size_t i = 0; i < m_w.size(); ++i) {
        m_levels[i].assign(size_t(m_w[i]) * m_h[i], clear_w);
        m_visits[i].assign(size_t(m_w[i]) * m_h[i], 0);
    }
}

void ZPyramid::rebuild() {
    for (size_t l = 1; l < m_levels.size(); ++l)
        for (int y = 0; y < m_h[l]; ++y)
            for (int x = 0; x < m_w[l]; ++x) m_levels[l][size_t(y) * m_w[l] + x] = farthest_child(int(l), x, y);
}

bool ZPyramid::rect_visible(int x0, int y0, int x1, int y1, float w_nearest, uint64_t& cells_visited) {
    m_rx0 = x0; m_ry0 = y0; m_rx1 = x1; m_ry1 = y1;
    // Step 1 (seed 2.2) looks up the finest cell enclosing the rectangle. A rectangle that
    // straddles a coarse cell boundary would start at a much coarser cell than its size (the
    // root, for one crossing the window's center), so start instead at the finest level where
    // it spans at most 2 x 2 cells and test those: the same cells the descent would reach next.
    int l = 0;
    while (l + 1 < int(m_levels.size()) && ((x1 >> l) - (x0 >> l) > 1 || (y1 >> l) - (y0 >> l) > 1)) ++l;
    for (int y = y0 >> l; y <= (y1 >> l); ++y)
        for (int x = x0 >> l; x <= (x1 >> l); ++x)
            if (visible(l, x, y, w_nearest, cells_visited)) return true;
    return false;
}

bool ZPyramid::visible(int l, int cx, int cy, float w, uint64_t& cells) {
    const size_t idx = size_t(cy) * m_w[l] + cx;
    ++m_visits[l][idx];
    ++cells;
    // Step 2: nearer than nothing in this cell -> hidden here.
    if (w < m_levels[l][idx]) return false;
    if (l == 0) return true;
    // Otherwise recurse into the children that overlap the rectangle.
    const int cl = l - 1;
    const int xa = std::max(2 * cx, m_rx0 >> cl), xb = std::min(2 * cx + 1, m_rx1 >> cl);
    const int ya = std::max(2 * cy, m_ry0 >> cl), yb = std::min(2 * cy + 1, m_ry1 >> cl);
    for (int y = ya; y <= yb; ++y)
        for (int x = xa; x <= xb; ++x)
            if (visible(cl, x, y, w, cells)) return true;
    return false;
}

}  // namespace hiviz
