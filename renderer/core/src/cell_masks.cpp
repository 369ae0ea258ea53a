// Vector versions of the cell masks (cell_masks.h), chosen at run time by the CPU's features: the
// core is built for x86-64-v2, so these are compiled for their targets function by function.
#include "cell_masks.h"

#include <cstdlib>
#include <cstring>

#if defined(__x86_64__) && (defined(__GNUC__) || defined(__clang__))
#include <immintrin.h>
#define HIVIZ_X86_VECTOR 1
#endif

namespace hiviz {

#ifdef HIVIZ_X86_VECTOR
namespace {

__attribute__((target("avx512f"))) Mask64 cell_mask_avx512(const CellEdge* edges, int n, const CellSamples& s) {
    Mask64 inside = kAllOnes;
    for (int i = 0; i < n && inside; ++i) {
        const __m512d e0 = _mm512_set1_pd(edges[i].e0), a = _mm512_set1_pd(edges[i].a), b = _mm512_set1_pd(edges[i].b);
        Mask64 m = 0;
        for (int v = 0; v < 8; ++v) {
            const __m512d e = _mm512_fmadd_pd(a, _mm512_load_pd(s.x + 8 * v), _mm512_fmadd_pd(b, _mm512_load_pd(s.y + 8 * v), e0));
            m |= Mask64(_mm512_cmp_pd_mask(e, _mm512_setzero_pd(), _CMP_GE_OQ)) << (8 * v);
        }
        inside &= m;
    }
    return inside;
}

__attribute__((target("avx2,fma"))) Mask64 cell_mask_avx2(const CellEdge* edges, int n, const CellSamples& s) {
    Mask64 inside = kAllOnes;
    for (int i = 0; i < n && inside; ++i) {
        const __m256d e0 = _mm256_set1_pd(edges[i].e0), a = _mm256_set1_pd(edges[i].a), b = _mm256_set1_pd(edges[i].b);
        Mask64 m = 0;
        for (int v = 0; v < 16; ++v) {
            const __m256d e = _mm256_fmadd_pd(a, _mm256_load_pd(s.x + 4 * v), _mm256_fmadd_pd(b, _mm256_load_pd(s.y + 4 * v), e0));
            m |= Mask64(_mm256_movemask_pd(_mm256_cmp_pd(e, _mm256_setzero_pd(), _CMP_GE_OQ))) << (4 * v);
        }
        inside &= m;
    }
    return inside;
}

struct Choice {
    CellMaskFunction function;
    const char* name;
};

Choice choose() {
    const char* env = std::getenv("HIVIZ_CELL_MASKS");
    const bool table = env && std::strcmp(env, "table") == 0, avx2 = env && std::strcmp(env, "avx2") == 0;
    if (table) return {nullptr, "table"};
    __builtin_cpu_init();
    if (!avx2 && __builtin_cpu_supports("avx512f")) return {cell_mask_avx512, "avx512"};
    if (__builtin_cpu_supports("avx2") && __builtin_cpu_supports("fma")) return {cell_mask_avx2, "avx2"};
    return {nullptr, "table"};
}

const Choice& choice() {
    static const Choice c = choose();
    return c;
}

}  // namespace

CellMaskFunction cell_mask_function() { return choice().function; }
const char* cell_mask_path() { return choice().name; }

#else

CellMaskFunction cell_mask_function() { return nullptr; }
const char* cell_mask_path() { return "table"; }

#endif

}  // namespace hiviz
