// Triage coverage masks and the edge-mask tables that drive hierarchical polygon tiling.
//
// This work is based on: N. Greene, "Hierarchical Polygon Tiling with Coverage Masks"
// (the seed's second paper), sections 3 and 4.2.
//
// A cell of the coverage pyramid is a square split into 8 x 8 subcells; bit k = j * 8 + i is
// subcell (i, j), i to the right, j down (raster space). A triage mask is the pair (C, V) of
// covered and vacant bits; the active region is ~(C | V) (section 3, Figure 1).
//
// Edges are integer edge functions in global fixed-point raster space (raster.h):
// E(X, Y) = dx (Y - py) - dy (X - px) + offset, a sample is inside when E >= 0. The offset folds
// in the fill rule (-1 for edges that do not own their points) or, for conservative silhouettes,
// a dilation. A square is inside an edge when E >= 0 at its four corners (E is affine, the square
// convex), outside when E < 0 at all four, and crossed otherwise.
//
// Tables (section 4.2): the perimeter of the canonical square is cut into 64 intervals per side,
// 256 in all, numbered clockwise on screen from the top-left corner: top (left to right), right
// (top to bottom), bottom (right to left), left (bottom to top). A crossing edge enters the
// square in one interval and leaves in another; the pair indexes a table entry. Entries are
// stored once per unordered pair: the reversed edge is the complement (C, V) -> (V, C).
// Each entry is built conservatively: the four endpoints of the two intervals span a
// quadrilateral that contains every line through both intervals; subcells (or samples) touching
// it are active (unsure); the others are on one side of every such line, read off the line
// through the interval midpoints.
//
// Departure: the finest level's one-bit tables (per jitter pattern) also carry the "unsure"
// samples, those within the quadrilateral, so they can be settled by evaluating the exact edge
// function there ("exact" masks). The image then equals the z-buffer's at the same jittered
// samples; the paper's pure table lookup is kept as the "table" mode (midpoint line).
#pragma once

#include <algorithm>
#include <cstdint>

namespace hiviz {

using Mask64 = uint64_t;
constexpr Mask64 kAllOnes = ~Mask64(0);
constexpr int kCellSide = 8;  // subcells per side of a mask

// The subcells (i, j) of a mask with i0 <= i <= i1 and j0 <= j <= j1, clipped to the mask
// (0 where nothing is left).
inline Mask64 subcell_block(int i0, int j0, int i1, int j1) {
    i0 = std::max(i0, 0); j0 = std::max(j0, 0);
    i1 = std::min(i1, kCellSide - 1); j1 = std::min(j1, kCellSide - 1);
    if (i0 > i1 || j0 > j1) return 0;
    const Mask64 row = (0xFFu >> (7 - i1)) & (0xFFu << i0);
    const Mask64 rows = (kAllOnes >> (8 * (7 - j1))) & (kAllOnes << (8 * j0));
    return (row * 0x0101010101010101ull) & rows;
}

struct TriageMask {
    Mask64 c = 0;         // covered subcells
    Mask64 v = kAllOnes;  // vacant subcells
};

constexpr int kIntervalsPerSide = 64;
constexpr int kPerimeterIntervals = 4 * kIntervalsPerSide;
// One entry per pair of intervals on different sides (a line never enters and leaves through one
// side): 6 pairs of sides x 64 x 64, a quarter fewer than all pairs, so the tables take less cache.
constexpr int kTableEntries = 6 * kIntervalsPerSide * kIntervalsPerSide;

enum class EdgeClass : uint8_t { Inside, Outside, Crossing };

struct EdgeCrossing {
    EdgeClass cls;
    uint16_t entry = 0, exit = 0;  // perimeter intervals where the line enters and leaves
};

// How an edge meets an axis-aligned cell whose corner values of E are e0 (top-left), e0 + right,
// e0 + right + down and e0 + down (clockwise on screen), given 1 / right and 1 / down (the
// edge's, scaled per level): along a side E changes by right or down, so a crossing takes a
// multiplication, not a division.
inline EdgeCrossing classify_edge(int64_t e0, int64_t right, int64_t down, double inv_right, double inv_down) {
    const int64_t e1 = e0 + right, e2 = e1 + down, e3 = e0 + down;
    const bool p0 = e0 >= 0, p1 = e1 >= 0, p2 = e2 >= 0, p3 = e3 >= 0;
    if (p0 && p1 && p2 && p3) return {EdgeClass::Inside};
    if (!(p0 | p1 | p2 | p3)) return {EdgeClass::Outside};
    const int64_t e[4] = {e0, e1, e2, e3};
    const bool p[4] = {p0, p1, p2, p3};
    // t = e[side] / (e[side] - e[side + 1]): -e0 / right, -e1 / down, e2 / right, e3 / down.
    const double inv[4] = {-inv_right, -inv_down, inv_right, inv_down};
    EdgeCrossing r{EdgeClass::Crossing};
    for (int side = 0; side < 4; ++side) {
        if (p[side] == p[(side + 1) & 3]) continue;
        const double t = double(e[side]) * inv[side];
        int k = int(t * kIntervalsPerSide);
        k = k < 0 ? 0 : (k >= kIntervalsPerSide ? kIntervalsPerSide - 1 : k);
        const uint16_t interval = uint16_t(side * kIntervalsPerSide + k);
        if (p[side]) r.entry = interval; else r.exit = interval;
    }
    return r;
}

// Intervals a < b on sides sa < sb: the side pair (0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3)
// numbered 0 to 5, then the intervals within their sides.
inline int table_index(int a, int b) {
    const int sa = a / kIntervalsPerSide, sb = b / kIntervalsPerSide;
    const int pair = sa * 3 - sa * (sa - 1) / 2 + (sb - sa - 1);
    return (pair * kIntervalsPerSide + a % kIntervalsPerSide) * kIntervalsPerSide + b % kIntervalsPerSide;
}

// Triage masks of an edge crossing a cell whose 8 x 8 subcells are squares (section 4.2).
struct TriageTable {
    TriageMask entries[kTableEntries];
    TriageMask lookup(const EdgeCrossing& x) const {
        if (x.entry < x.exit) return entries[table_index(x.entry, x.exit)];
        const TriageMask& m = entries[table_index(x.exit, x.entry)];
        return {m.v, m.c};  // the reversed edge: the complement
    }
};

// One-bit masks of an edge crossing a cell of 64 point samples at given positions.
struct FineEdgeMask {
    Mask64 in;      // samples inside for every line through the two intervals
    Mask64 unsure;  // samples within the quadrilateral: settled exactly, or by `mid`
    Mask64 mid;     // unsure samples inside the line through the interval midpoints (table mode)
};

// Stored as two arrays: `in` and `unsure` (all exact masks read), and `mid` apart (only the
// table-mask mode reads it), so the part read per pyramid cell is 16 bytes an entry, not 24.
struct FineTable {
    struct Sure {
        Mask64 in, unsure;
    };
    Sure sure[kTableEntries];
    Mask64 mid[kTableEntries];
    void set(int index, const FineEdgeMask& m) {
        sure[index] = {m.in, m.unsure};
        mid[index] = m.mid;
    }
    // `in` and `unsure` only (`mid` left 0), for the exact masks.
    FineEdgeMask lookup_exact(const EdgeCrossing& x) const {
        if (x.entry < x.exit) {
            const Sure& m = sure[table_index(x.entry, x.exit)];
            return {m.in, m.unsure, 0};
        }
        const Sure& m = sure[table_index(x.exit, x.entry)];
        return {~(m.in | m.unsure), m.unsure, 0};
    }
    FineEdgeMask lookup(const EdgeCrossing& x) const {
        FineEdgeMask m = lookup_exact(x);
        const bool forward = x.entry < x.exit;
        const Mask64 stored = mid[forward ? table_index(x.entry, x.exit) : table_index(x.exit, x.entry)];
        m.mid = forward ? stored : m.unsure & ~stored;  // the reversed edge: the other unsure samples
        return m;
    }
};

// The tables, built on first use (thread-safe) and shared by every render.
const TriageTable& triage_table();
// The 64 jittered samples of pattern `pattern` (sampling.h, 8 x 8 per pixel) within a pixel.
const FineTable& jittered_pixel_table(int pattern);
// The 64 pixel centers of an 8 x 8 block of pixels (point sampling, section 4.5).
const FineTable& pixel_block_table();
// Builds every table above now (about 0.2 s) rather than on a process's first tiling frame, so
// processes forked afterwards (the farm's work horses, the local pool) share them.
void build_mask_tables();
// How many of the tables above this process has built so far (each is built once).
int mask_tables_built();

}  // namespace hiviz
