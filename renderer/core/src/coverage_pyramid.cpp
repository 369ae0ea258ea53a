// Coverage pyramid set-up and upward propagation (4.1, LISTING 1).
#include "coverage_pyramid.h"

namespace hiviz {

void CoveragePyramid::reset(int nx, int ny, const std::function<Mask64(int, int)>& initial) {
    m_nx.assign(1, nx);
    m_ny.assign(1, ny);
    // At least one triage level: the root mask.
    do {
        m_nx.push_back((m_nx.back() + kCellSide - 1) / kCellSide);
        m_ny.push_back((m_ny.back() + kCellSide - 1) / kCellSide);
    } while (m_nx.back() > 1 || m_ny.back() > 1);

    m_triage.resize(m_nx.size());
    if (!initial) {
        // Every sample vacant: a subcell is vacant when it lies wholly inside the window's cells,
        // covered when it lies wholly beyond them (no sample is sought there), neither between.
        m_fine.assign(size_t(nx) * ny, 0);
        int64_t span = 1;  // level-0 cells per side of a level l - 1 cell
        for (int l = 1; l < levels(); ++l, span *= kCellSide) {
            m_triage[l].resize(size_t(m_nx[l]) * m_ny[l]);
            for (int y = 0; y < m_ny[l]; ++y)
                for (int x = 0; x < m_nx[l]; ++x) {
                    // Per axis, the first ix (iy) subcells lie wholly inside the window's cells
                    // and the first bx (by) inside the level below.
                    const int ix = int(nx / span) - x * kCellSide, iy = int(ny / span) - y * kCellSide;
                    const int bx = m_nx[l - 1] - x * kCellSide, by = m_ny[l - 1] - y * kCellSide;
                    m_triage[l][size_t(y) * m_nx[l] + x] = TriageMask{~subcell_block(0, 0, bx - 1, by - 1),
                                                                      subcell_block(0, 0, ix - 1, iy - 1)};
                }
        }
        return;
    }
    m_fine.resize(size_t(nx) * ny);
    for (int y = 0; y < ny; ++y)
        for (int x = 0; x < nx; ++x) m_fine[size_t(y) * nx + x] = initial(x, y);
    for (int l = 1; l < levels(); ++l) {
        m_triage[l].assign(size_t(m_nx[l]) * m_ny[l], TriageMask{});
        for (int y = 0; y < m_ny[l]; ++y)
            for (int x = 0; x < m_nx[l]; ++x) {
                TriageMask m{0, 0};
                for (int j = 0; j < kCellSide; ++j)
                    for (int i = 0; i < kCellSide; ++i) {
                        const Mask64 bit = Mask64(1) << (j * kCellSide + i);
                        const int cx = x * kCellSide + i, cy = y * kCellSide + j;
                        if (cx >= m_nx[l - 1] || cy >= m_ny[l - 1] || cell_covered(l - 1, cx, cy)) m.c |= bit;
                        else if (cell_vacant(l - 1, cx, cy)) m.v |= bit;
                    }
                m_triage[l][size_t(y) * m_nx[l] + x] = m;
            }
    }
}

void CoveragePyramid::propagate_up(int l, int x, int y) {
    for (; l < root(); ++l) {
        const Mask64 bit = Mask64(1) << ((y % kCellSide) * kCellSide + (x % kCellSide));
        const bool covered = cell_covered(l, x, y), vacant = cell_vacant(l, x, y);
        x /= kCellSide;
        y /= kCellSide;
        TriageMask& p = triage(l + 1, x, y);
        const TriageMask before = p;
        if (covered) p.c |= bit; else p.c &= ~bit;
        if (vacant) p.v |= bit; else p.v &= ~bit;
        if (p.c == before.c && p.v == before.v) return;
    }
}

uint64_t CoveragePyramid::bytes() const {
    uint64_t b = m_fine.size() * sizeof(Mask64);
    for (const auto& t : m_triage) b += t.size() * sizeof(TriageMask);
    return b;
}

}  // namespace hiviz
