// Small vector math. Knows nothing of scenes, cameras or rendering.
#pragma once

#include <algorithm>
#include <cmath>
#include <cstdint>

namespace hiviz {

struct Vec3 {
    float x = 0, y = 0, z = 0;
    constexpr Vec3() = default;
    constexpr Vec3(float x_, float y_, float z_) : x(x_), y(y_), z(z_) {}
    float operator[](int i) const { return i == 0 ? x : (i == 1 ? y : z); }
    float& operator[](int i) { return i == 0 ? x : (i == 1 ? y : z); }
};
inline Vec3 operator+(Vec3 a, Vec3 b) { return {a.x + b.x, a.y + b.y, a.z + b.z}; }
inline Vec3 operator-(Vec3 a, Vec3 b) { return {a.x - b.x, a.y - b.y, a.z - b.z}; }
inline Vec3 operator*(Vec3 a, float s) { return {a.x * s, a.y * s, a.z * s}; }
inline float dot(Vec3 a, Vec3 b) { return a.x * b.x + a.y * b.y + a.z * b.z; }
inline Vec3 cross(Vec3 a, Vec3 b) {
    return {a.y * b.z - a.z * b.y, a.z * b.x - a.x * b.z, a.x * b.y - a.y * b.x};
}
inline Vec3 vmin(Vec3 a, Vec3 b) { return {std::min(a.x, b.x), std::min(a.y, b.y), std::min(a.z, b.z)}; }
inline Vec3 vmax(Vec3 a, Vec3 b) { return {std::max(a.x, b.x), std::max(a.y, b.y), std::max(a.z, b.z)}; }
inline bool finite(Vec3 a) { return std::isfinite(a.x) && std::isfinite(a.y) && std::isfinite(a.z); }

// A point or direction in double precision, for building ordering structures from float meshes.
struct D3 {
    double x, y, z;
};
inline D3 operator+(D3 a, D3 b) { return {a.x + b.x, a.y + b.y, a.z + b.z}; }
inline D3 operator-(D3 a, D3 b) { return {a.x - b.x, a.y - b.y, a.z - b.z}; }
inline D3 operator*(D3 a, double s) { return {a.x * s, a.y * s, a.z * s}; }
inline double dot(D3 a, D3 b) { return a.x * b.x + a.y * b.y + a.z * b.z; }
inline D3 cross(D3 a, D3 b) { return {a.y * b.z - a.z * b.y, a.z * b.x - a.x * b.z, a.x * b.y - a.y * b.x}; }

struct Box3 {
    Vec3 lo{INFINITY, INFINITY, INFINITY};
    Vec3 hi{-INFINITY, -INFINITY, -INFINITY};
    void extend(Vec3 p) { lo = vmin(lo, p); hi = vmax(hi, p); }
    void extend(const Box3& b) { lo = vmin(lo, b.lo); hi = vmax(hi, b.hi); }
    bool empty() const { return !(lo.x <= hi.x && lo.y <= hi.y && lo.z <= hi.z); }
    Vec3 corner(int i) const { return {(i & 1) ? hi.x : lo.x, (i & 2) ? hi.y : lo.y, (i & 4) ? hi.z : lo.z}; }
};

// A 3x4 affine map, row-major: p' = M[:, :3] p + M[:, 3]. float for vertices, built in double.
struct Affine {
    float m[12] = {1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0};
    Vec3 apply(Vec3 p) const {
        return {m[0] * p.x + m[1] * p.y + m[2] * p.z + m[3],
                m[4] * p.x + m[5] * p.y + m[6] * p.z + m[7],
                m[8] * p.x + m[9] * p.y + m[10] * p.z + m[11]};
    }
};

struct AffineD {
    double m[12] = {1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0};
    static AffineD from(const float* f) { AffineD a; for (int i = 0; i < 12; ++i) a.m[i] = f[i]; return a; }
    AffineD operator*(const AffineD& b) const {  // (this o b)(p) = this(b(p))
        AffineD r;
        for (int i = 0; i < 3; ++i) {
            for (int j = 0; j < 4; ++j) {
                double v = m[i * 4 + 0] * b.m[0 * 4 + j] + m[i * 4 + 1] * b.m[1 * 4 + j] + m[i * 4 + 2] * b.m[2 * 4 + j];
                if (j == 3) v += m[i * 4 + 3];
                r.m[i * 4 + j] = v;
            }
        }
        return r;
    }
    // Inverse of an invertible affine map; det == 0 gives the zero map (a degenerate instance
    // is culled before anyone asks for its inverse).
    AffineD inverse() const {
        const double* a = m;
        double c00 = a[5] * a[10] - a[6] * a[9], c01 = a[6] * a[8] - a[4] * a[10], c02 = a[4] * a[9] - a[5] * a[8];
        double det = a[0] * c00 + a[1] * c01 + a[2] * c02;
        AffineD r;
        double inv = det == 0 ? 0 : 1 / det;
        r.m[0] = c00 * inv; r.m[1] = (a[2] * a[9] - a[1] * a[10]) * inv; r.m[2] = (a[1] * a[6] - a[2] * a[5]) * inv;
        r.m[4] = c01 * inv; r.m[5] = (a[0] * a[10] - a[2] * a[8]) * inv; r.m[6] = (a[2] * a[4] - a[0] * a[6]) * inv;
        r.m[8] = c02 * inv; r.m[9] = (a[1] * a[8] - a[0] * a[9]) * inv; r.m[10] = (a[0] * a[5] - a[1] * a[4]) * inv;
        for (int i = 0; i < 3; ++i)
            r.m[i * 4 + 3] = -(r.m[i * 4 + 0] * a[3] + r.m[i * 4 + 1] * a[7] + r.m[i * 4 + 2] * a[11]);
        return r;
    }
    double det() const {
        const double* a = m;
        return a[0] * (a[5] * a[10] - a[6] * a[9]) + a[1] * (a[6] * a[8] - a[4] * a[10]) + a[2] * (a[4] * a[9] - a[5] * a[8]);
    }
    Affine to_float() const { Affine f; for (int i = 0; i < 12; ++i) f.m[i] = float(m[i]); return f; }
    // A rotation (or mirror) times a uniform scale, to `tol` relative: it keeps angles, and
    // scales every length alike.
    bool is_similarity(double tol = 1e-6) const {
        const double* r[3] = {m, m + 4, m + 8};
        auto dot3 = [](const double* a, const double* b) { return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]; };
        const double s2 = (dot3(r[0], r[0]) + dot3(r[1], r[1]) + dot3(r[2], r[2])) / 3;
        if (!(s2 > 0)) return false;
        for (int i = 0; i < 3; ++i) {
            if (std::fabs(dot3(r[i], r[i]) - s2) > tol * s2) return false;
            if (std::fabs(dot3(r[i], r[(i + 1) % 3])) > tol * s2) return false;
        }
        return true;
    }
    void apply(const double p[3], double out[3]) const {
        for (int i = 0; i < 3; ++i) out[i] = m[i * 4] * p[0] + m[i * 4 + 1] * p[1] + m[i * 4 + 2] * p[2] + m[i * 4 + 3];
    }
};

}  // namespace hiviz
