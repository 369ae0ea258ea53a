// Checks that name both operands. HIVIZ_CHECK* throw std::invalid_argument (bad input from the
// caller: the bindings turn it into a Python ValueError); HIVIZ_DCHECK* vanish in release builds
// and guard internal invariants on hot paths (after pbrt-v4's util/check.h).
#pragma once

#include <sstream>
#include <stdexcept>
#include <string>

namespace hiviz {

[[noreturn]] inline void fail(const std::string& message) { throw std::invalid_argument(message); }

template <typename A, typename B>
[[noreturn]] void fail_compare(const char* expr, const A& a, const B& b, const std::string& what) {
    std::ostringstream os;
    os << what << " (" << expr << " with " << a << " vs " << b << ")";
    fail(os.str());
}

}  // namespace hiviz

#define HIVIZ_CHECK(cond, what) \
    do { if (!(cond)) ::hiviz::fail(what); } while (0)
#define HIVIZ_CHECK_OP(a, op, b, what) \
    do { auto va_ = (a); auto vb_ = (b); \
         if (!(va_ op vb_)) ::hiviz::fail_compare(#a " " #op " " #b, va_, vb_, what); } while (0)
#define HIVIZ_CHECK_LT(a, b, what) HIVIZ_CHECK_OP(a, <, b, what)
#define HIVIZ_CHECK_LE(a, b, what) HIVIZ_CHECK_OP(a, <=, b, what)
#define HIVIZ_CHECK_GT(a, b, what) HIVIZ_CHECK_OP(a, >, b, what)
#define HIVIZ_CHECK_EQ(a, b, what) HIVIZ_CHECK_OP(a, ==, b, what)

#ifdef NDEBUG
#define HIVIZ_DCHECK(cond) do { } while (0)
#else
#include <cassert>
#define HIVIZ_DCHECK(cond) assert(cond)
#endif
