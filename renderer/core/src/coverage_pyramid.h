// The coverage pyramid (seed, "Hierarchical Polygon Tiling with Coverage Masks", 4.1, Figure 2).
//
// Level 0 (the finest) holds one-bit masks: each bit a raster sample, set once covered. With
// 8 x 8 oversampling a level-0 cell is a pixel and its bits are the pixel's 64 jittered samples;
// point sampled (4.5), a level-0 cell is an 8 x 8 block of pixels and its bits are their centers.
// Every coarser level holds triage masks (C, V) over 8 x 8 cells of the level below, up to a
// single root mask. A covered subcell has every sample under it covered, a vacant one none; an
// active one some. Masks under a covered subcell are stale and never read again.
//
// Levels are sized for the window, not for powers of 8: level l has ceil(n / 8^l) cells per
// side; children beyond the last cell (and samples outside the window) start out covered, so
// nothing is ever tiled there. Memory is 64 bits per level-0 cell plus 128 per triage mask:
// a little over one bit per sample (4.1).
#pragma once

#include <cstdint>
#include <functional>
#include <vector>

#include "coverage_masks.h"

namespace hiviz {

class CoveragePyramid {
public:
    // `nx` x `ny` level-0 cells; `initial(x, y)` gives a cell's pre-covered samples (outside the
    // window), 0 for a cell wholly inside; an empty `initial` starts every sample vacant.
    void reset(int nx, int ny, const std::function<Mask64(int, int)>& initial);

    int levels() const { return int(m_nx.size()); }  // level 0 .. levels() - 1 (the root)
    int root() const { return levels() - 1; }
    int nx(int l) const { return m_nx[l]; }
    int ny(int l) const { return m_ny[l]; }

    Mask64& fine(int x, int y) { return m_fine[size_t(y) * m_nx[0] + x]; }
    TriageMask& triage(int l, int x, int y) { return m_triage[l][size_t(y) * m_nx[l] + x]; }

    // Is the level-l cell (x, y) wholly covered / wholly vacant?
    bool cell_covered(int l, int x, int y) {
        return l == 0 ? fine(x, y) == kAllOnes : triage(l, x, y).c == kAllOnes;
    }
    bool cell_vacant(int l, int x, int y) { return l == 0 ? fine(x, y) == 0 : triage(l, x, y).v == kAllOnes; }

    // After the level-l cell (x, y) changed: carry its status into its parent's subcell bit and
    // on up, stopping where nothing changes (the propagation step of LISTING 1, for a polygon
    // tiled into a cell below the root).
    void propagate_up(int l, int x, int y);

    uint64_t bytes() const;

private:
    std::vector<int> m_nx, m_ny;
    std::vector<Mask64> m_fine;
    std::vector<std::vector<TriageMask>> m_triage;  // index 0 unused
};

}  // namespace hiviz
