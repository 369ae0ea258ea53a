// hiviz core: camera, window and the conventions every part of the core shares.
//
// Conventions (DESIGN.md "Conventions"):
// - World space is right-handed, +Y up, meters. The camera looks down its local -Z with +Y up;
//   `rotation` maps camera axes to world axes (columns: right, up, backward).
// - Depth d is the distance from the camera plane along the view axis: d = -z_camera > 0.
//   Buffers store w = 1/d, which is affine in screen space (so it interpolates exactly); nearer
//   means larger w. Results report Z = d, +inf where nothing was hit.
// - Raster space is the full frame in pixels: (0, 0) is the top-left corner of the top-left
//   pixel, y grows down, the point sample of pixel (x, y) is at (x + 0.5, y + 0.5).
//   rx = W/2 + k x/d, ry = H/2 - k y/d with k = (H/2) / tan(fov_y/2): square pixels.
// - A window is a rectangle of whole pixels of the full frame. Everything a window computes is a
//   function of global raster positions only, so a window's pixels equal the frame's there.
#pragma once

#include <cstdint>

#include "util/math.h"

namespace hiviz {

constexpr int kMaxFrameSize = 32768;

struct Window {
    int x0 = 0, y0 = 0, w = 0, h = 0;
};

// A plane a x + b y + c z + d >= 0 (inside) in camera space.
struct Plane {
    double a = 0, b = 0, c = 0, d = 0;
    double eval(double x, double y, double z) const { return a * x + b * y + c * z + d; }
    float evalf(Vec3 p) const { return float(a) * p.x + float(b) * p.y + float(c) * p.z + float(d); }
};

struct Camera {
    double position[3] = {0, 0, 0};
    double rotation[9] = {1, 0, 0, 0, 1, 0, 0, 0, 1};  // world-from-camera, row-major
    double fov_y_degrees = 50;
    double near_plane = 0.1, far_plane = 1000;
    int width = 512, height = 512;

    // Derived by prepare(): camera-from-world, pixels per unit at depth 1.
    AffineD view;
    double k = 1;

    void prepare();  // validates (throws std::invalid_argument) and derives
    void project(double x, double y, double z, double& rx, double& ry) const {
        double d = -z;
        rx = 0.5 * width + k * x / d;
        ry = 0.5 * height - k * y / d;
    }
    // The planes bounding raster x in [x0, x1] and y in [y0, y1] (any reals), near and far.
    void frustum(double x0, double y0, double x1, double y1, Plane out[6]) const;
};

}  // namespace hiviz
