// Phase timings for the stats record.
#pragma once

#include <chrono>

namespace hiviz {

// Milliseconds since `t`, on the steady clock.
inline double ms_since(std::chrono::steady_clock::time_point t) {
    return std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t).count();
}

}  // namespace hiviz
