// Construction of the edge-mask tables by the conservative procedure of section 4.2.
#include "coverage_masks.h"

#include <algorithm>
#include <atomic>
#include <cmath>
#include <cstdlib>
#include <mutex>
#include <new>

#if defined(__linux__)
#include <sys/mman.h>
#endif

#include "sampling.h"

namespace hiviz {

namespace {

struct P2 {
    double x, y;
};
P2 operator-(P2 a, P2 b) { return {a.x - b.x, a.y - b.y}; }
double cross(P2 a, P2 b) { return a.x * b.y - a.y * b.x; }

// A point on the canonical square's perimeter at `s` intervals from the top-left corner.
P2 perimeter_point(double s) {
    const int side = std::min(3, int(s / kIntervalsPerSide));
    const double t = (s - side * kIntervalsPerSide) / kIntervalsPerSide;
    switch (side) {
        case 0: return {t, 0};
        case 1: return {1, t};
        case 2: return {1 - t, 1};
        default: return {0, 1 - t};
    }
}

// Slack for the float error of intercepts (relative to the cell side; intercepts are good to
// about 1e-15): anything this close to the quadrilateral counts as touching it.
constexpr double kEps = 1e-7;

// The quadrilateral spanned by two perimeter intervals, as a counter-clockwise convex polygon
// (in the y-down frame: positive cross products), and the midpoint line.
struct IntervalPair {
    P2 hull[4];
    int n = 0;
    P2 m0, m1;  // midpoint line, directed from the entry interval to the exit interval

    IntervalPair(int entry, int exit) {
        P2 pts[4] = {perimeter_point(entry), perimeter_point(entry + 1), perimeter_point(exit),
                     perimeter_point(exit + 1)};
        std::sort(pts, pts + 4, [](P2 a, P2 b) { return a.x < b.x || (a.x == b.x && a.y < b.y); });
        // Monotone chain on four points.
        P2 h[8];
        int k = 0;
        for (int i = 0; i < 4; ++i) {
            while (k >= 2 && cross(h[k - 1] - h[k - 2], pts[i] - h[k - 2]) <= 0) --k;
            h[k++] = pts[i];
        }
        for (int i = 2, t = k + 1; i >= 0; --i) {
            while (k >= t && cross(h[k - 1] - h[k - 2], pts[i] - h[k - 2]) <= 0) --k;
            h[k++] = pts[i];
        }
        n = k - 1;
        for (int i = 0; i < n; ++i) hull[i] = h[i];
        m0 = perimeter_point(entry + 0.5);
        m1 = perimeter_point(exit + 0.5);
    }

    // Signed distance of p from hull edge i (positive inside).
    double edge_distance(int i, P2 p) const {
        const P2 a = hull[i], b = hull[(i + 1) % n];
        const P2 d = b - a;
        return cross(d, p - a) / std::sqrt(d.x * d.x + d.y * d.y);
    }
    bool touches_point(P2 p) const {
        for (int i = 0; i < n; ++i)
            if (edge_distance(i, p) < -kEps) return false;
        return true;
    }
    // Separating axes: the square's two axes and the hull's edge normals.
    bool touches_square(double x0, double y0, double x1, double y1) const {
        double hx0 = 1e9, hy0 = 1e9, hx1 = -1e9, hy1 = -1e9;
        for (int i = 0; i < n; ++i) {
            hx0 = std::min(hx0, hull[i].x); hx1 = std::max(hx1, hull[i].x);
            hy0 = std::min(hy0, hull[i].y); hy1 = std::max(hy1, hull[i].y);
        }
        if (hx0 > x1 + kEps || hx1 < x0 - kEps || hy0 > y1 + kEps || hy1 < y0 - kEps) return false;
        const P2 corners[4] = {{x0, y0}, {x1, y0}, {x1, y1}, {x0, y1}};
        for (int i = 0; i < n; ++i) {
            double best = -1e9;
            for (const P2& c : corners) best = std::max(best, edge_distance(i, c));
            if (best < -kEps) return false;  // the whole square beyond this hull edge
        }
        return true;
    }
    bool inside_midline(P2 p) const { return cross(m1 - m0, p - m0) > 0; }
};

template <class Visit>
void for_each_pair(Visit&& visit) {
    for (int b = 1; b < kPerimeterIntervals; ++b)
        for (int a = 0; a < b; ++a) {
            if (a / kIntervalsPerSide == b / kIntervalsPerSide) continue;  // never a crossing
            visit(a, b);
        }
}

void build_triage(TriageTable* t) {
    for (TriageMask& m : t->entries) m = {0, 0};
    for_each_pair([&](int a, int b) {
        const IntervalPair q(a, b);
        TriageMask m{0, 0};
        for (int j = 0; j < kCellSide; ++j)
            for (int i = 0; i < kCellSide; ++i) {
                const double x0 = double(i) / kCellSide, y0 = double(j) / kCellSide;
                const double x1 = double(i + 1) / kCellSide, y1 = double(j + 1) / kCellSide;
                if (q.touches_square(x0, y0, x1, y1)) continue;  // active
                const Mask64 bit = Mask64(1) << (j * kCellSide + i);
                if (q.inside_midline({0.5 * (x0 + x1), 0.5 * (y0 + y1)})) m.c |= bit; else m.v |= bit;
            }
        t->entries[table_index(a, b)] = m;
    });
}

void build_fine(FineTable* t, const P2 samples[64]) {
    for (int i = 0; i < kTableEntries; ++i) t->set(i, {0, kAllOnes, 0});
    for_each_pair([&](int a, int b) {
        const IntervalPair q(a, b);
        FineEdgeMask m{0, 0, 0};
        for (int k = 0; k < 64; ++k) {
            const Mask64 bit = Mask64(1) << k;
            const bool in = q.inside_midline(samples[k]);
            if (q.touches_point(samples[k])) {
                m.unsure |= bit;
                if (in) m.mid |= bit;
            } else if (in) {
                m.in |= bit;
            }
        }
        t->set(table_index(a, b), m);
    });
}

// Every table in one block, on 2 MB pages where the kernel gives them (Linux's transparent huge
// pages, on request): tiling reads random entries of 5 MB of tables, and with 4 KB pages most
// lookups also missed the TLB. Built on first use, kept for the process.
struct TableArena {
    TriageTable triage;
    FineTable block;  // next to the triage table: point sampling touches one 2 MB page
    FineTable jittered[kJitterPatterns];
};

TableArena& arena() {
    static TableArena* const a = [] {
        constexpr size_t kPage = size_t(2) << 20;
        const size_t bytes = (sizeof(TableArena) + kPage - 1) / kPage * kPage;
        void* p = std::aligned_alloc(kPage, bytes);
        if (!p) throw std::bad_alloc();
#if defined(__linux__) && defined(MADV_HUGEPAGE)
        madvise(p, bytes, MADV_HUGEPAGE);  // advice only: without it, ordinary pages
#endif
        return new (p) TableArena;
    }();
    return *a;
}

std::atomic<int> g_tables_built{0};  // mask_tables_built()

}  // namespace

const TriageTable& triage_table() {
    static const TriageTable* const table = [] {
        build_triage(&arena().triage);
        ++g_tables_built;
        return &arena().triage;
    }();
    return *table;
}

const FineTable& jittered_pixel_table(int pattern) {
    static std::once_flag once[kJitterPatterns];
    std::call_once(once[pattern], [pattern] {
        const SamplePattern sp(kCellSide);
        P2 s[64];
        for (int k = 0; k < 64; ++k)
            s[k] = {double(sp.ox[pattern][k]) / double(kSubpixel), double(sp.oy[pattern][k]) / double(kSubpixel)};
        build_fine(&arena().jittered[pattern], s);
        ++g_tables_built;
    });
    return arena().jittered[pattern];
}

const FineTable& pixel_block_table() {
    static const FineTable* const table = [] {
        P2 s[64];
        for (int j = 0; j < kCellSide; ++j)
            for (int i = 0; i < kCellSide; ++i) s[j * kCellSide + i] = {(i + 0.5) / kCellSide, (j + 0.5) / kCellSide};
        build_fine(&arena().block, s);
        ++g_tables_built;
        return &arena().block;
    }();
    return *table;
}

void build_mask_tables() {
    triage_table();
    for (int p = 0; p < kJitterPatterns; ++p) jittered_pixel_table(p);
    pixel_block_table();
}

int mask_tables_built() { return g_tables_built.load(); }

}  // namespace hiviz
