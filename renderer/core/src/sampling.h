// Sample positions: point sampling at pixel centers, or s x s jittered supersampling.
//
// Positions are fixed point with kSubpixelBits fractional bits in global raster space, so a
// sample's position is a function of its global pixel and its index in the pixel only: windows
// and whole frames sample identically. The jitter of a pixel comes from one of kJitterPatterns
// tables chosen by a hash of the global pixel position (one repeated pattern gives patterned
// aliasing, as the tiling paper observed), with one jittered point per s x s sub-cell.
#pragma once

#include <cstdint>

namespace hiviz {

constexpr int kSubpixelBits = 8;
constexpr int64_t kSubpixel = 1 << kSubpixelBits;  // fixed-point units per pixel
constexpr int kJitterPatterns = 8;
constexpr int kMaxSamplesPerSide = 8;

inline uint64_t splitmix64(uint64_t x) {
    x += 0x9E3779B97F4A7C15ull;
    x = (x ^ (x >> 30)) * 0xBF58476D1CE4E5B9ull;
    x = (x ^ (x >> 27)) * 0x94D049BB133111EBull;
    return x ^ (x >> 31);
}

inline int jitter_pattern(int px, int py) {
    return int(splitmix64((uint64_t(uint32_t(py)) << 32) | uint32_t(px)) % kJitterPatterns);
}

// Offset of sample (i, j) of an s x s grid inside its pixel, in fixed-point units [0, 256).
struct SamplePattern {
    int s = 1;
    uint8_t ox[kJitterPatterns][kMaxSamplesPerSide * kMaxSamplesPerSide];
    uint8_t oy[kJitterPatterns][kMaxSamplesPerSide * kMaxSamplesPerSide];

    explicit SamplePattern(int samples_per_side) : s(samples_per_side) {
        const int cell = int(kSubpixel) / s;
        for (int p = 0; p < kJitterPatterns; ++p) {
            for (int j = 0; j < s; ++j) {
                for (int i = 0; i < s; ++i) {
                    int k = j * s + i;
                    if (s == 1) {  // point sampling: the pixel center
                        ox[p][k] = oy[p][k] = uint8_t(kSubpixel / 2);
                        continue;
                    }
                    uint64_t h = splitmix64((uint64_t(s) << 48) ^ (uint64_t(p) << 32) ^ uint64_t(k));
                    ox[p][k] = uint8_t(i * cell + int(h % uint64_t(cell)));
                    oy[p][k] = uint8_t(j * cell + int((h >> 32) % uint64_t(cell)));
                }
            }
        }
    }
};

}  // namespace hiviz
