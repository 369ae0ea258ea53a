// Exact one-bit masks of a level-0 cell's 64 samples, by vector compares of edge functions.
//
// Departure from the seed (4.2, 9): the paper reads the finest level's one-bit masks from tables
// indexed by where an edge crosses the cell; our exact masks (coverage_masks.h) read the table,
// then settle the samples it leaves unsure one by one. Where the CPU has AVX-512 or AVX2, the
// mask is instead computed whole: 64 edge-function values in 8 (or 16) vector compares. The
// result is the same mask, bit for bit (the values are exact, see below); it costs fewer cycles
// than the table's cache misses and the settle loop (ARCHITECTURE.md, "Tiling"). Other CPUs, and
// the paper's table mode, keep the tables.
//
// Exactness: a sample's value E0 + a x + b y has integer terms (fixed point, raster.h); where the
// edge crosses the cell |E0| <= (|a| + |b|) S0, and the offsets are below S0, so every partial sum
// is below 3 (|a| + |b|) S0. Under 2^53 doubles hold them exactly, whatever the order of
// operations: cell_edge_fits keeps |a| + |b| below 2^40 for cells of up to 2^11 units.
#pragma once

#include <cstdint>

#include "coverage_masks.h"

namespace hiviz {

// The 64 samples of a level-0 cell, as fixed-point offsets from its top-left corner; sample k is
// mask bit k.
struct alignas(64) CellSamples {
    double x[64], y[64];
};

// An edge function over a cell: E(k) = e0 + a x[k] + b y[k]; sample k is inside when E(k) >= 0.
struct CellEdge {
    double e0, a, b;
};

constexpr int kMaxCellSide = 1 << 11;  // fixed-point units a side of the largest level-0 cell

// Whether an edge with these steps has exact double values over cells of up to kMaxCellSide.
inline bool cell_edge_fits(int64_t dx, int64_t dy) {
    const uint64_t ax = dx < 0 ? uint64_t(0) - uint64_t(dx) : uint64_t(dx);
    const uint64_t ay = dy < 0 ? uint64_t(0) - uint64_t(dy) : uint64_t(dy);
    return ax < (uint64_t(1) << 39) && ay < (uint64_t(1) << 39);
}

// The samples inside all `n` edges (n >= 1).
using CellMaskFunction = Mask64 (*)(const CellEdge* edges, int n, const CellSamples& samples);

// This CPU's vector version (AVX-512F, else AVX2 with FMA), or nullptr: then the tables are used.
// HIVIZ_CELL_MASKS in the environment, read once, compares the paths: "table" makes it nullptr,
// "avx2" passes over AVX-512.
CellMaskFunction cell_mask_function();
// Which it is: "avx512", "avx2" or "table".
const char* cell_mask_path();

}  // namespace hiviz
