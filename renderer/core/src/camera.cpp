// Camera validation and the frustum planes of a raster rectangle.
#include "camera.h"

#include <cmath>
#include <string>

#include "util/check.h"

namespace hiviz {

void Camera::prepare() {
    for (double v : position) HIVIZ_CHECK(std::isfinite(v), "camera position must be finite");
    for (double v : rotation) HIVIZ_CHECK(std::isfinite(v), "camera rotation must be finite");
    HIVIZ_CHECK(std::isfinite(fov_y_degrees) && fov_y_degrees > 0 && fov_y_degrees < 180,
                "camera fov_y must be in (0, 180) degrees, got " + std::to_string(fov_y_degrees));
    HIVIZ_CHECK(std::isfinite(near_plane) && near_plane > 0, "camera near must be > 0, got " + std::to_string(near_plane));
    HIVIZ_CHECK(std::isfinite(far_plane), "camera far must be finite");
    HIVIZ_CHECK(near_plane < far_plane, "camera near must be < far (near " + std::to_string(near_plane) +
                                            ", far " + std::to_string(far_plane) + ")");
    HIVIZ_CHECK(width > 0 && height > 0 && width <= kMaxFrameSize && height <= kMaxFrameSize,
                "frame size must be within 1.." + std::to_string(kMaxFrameSize) + " pixels, got " +
                    std::to_string(width) + "x" + std::to_string(height));
    // The rotation must be orthonormal (up to float noise): it is a camera frame, not a skew.
    const double* r = rotation;
    for (int i = 0; i < 3; ++i) {
        for (int j = 0; j < 3; ++j) {
            double d = r[0 * 3 + i] * r[0 * 3 + j] + r[1 * 3 + i] * r[1 * 3 + j] + r[2 * 3 + i] * r[2 * 3 + j];
            HIVIZ_CHECK(std::fabs(d - (i == j ? 1.0 : 0.0)) < 1e-4, "camera rotation must be orthonormal");
        }
    }
    const double det = r[0] * (r[4] * r[8] - r[5] * r[7]) - r[1] * (r[3] * r[8] - r[5] * r[6]) + r[2] * (r[3] * r[7] - r[4] * r[6]);
    HIVIZ_CHECK(det > 0, "camera rotation must be a rotation (determinant +1), not a reflection");
    // camera-from-world = R^T (p - eye)
    for (int i = 0; i < 3; ++i) {
        for (int j = 0; j < 3; ++j) view.m[i * 4 + j] = r[j * 3 + i];
        view.m[i * 4 + 3] = -(r[0 * 3 + i] * position[0] + r[1 * 3 + i] * position[1] + r[2 * 3 + i] * position[2]);
    }
    k = 0.5 * height / std::tan(0.5 * fov_y_degrees * M_PI / 180.0);
}

void Camera::frustum(double x0, double y0, double x1, double y1, Plane out[6]) const {
    // rx >= x0  <=>  k x/d >= x0 - W/2  <=>  k x + (x0 - W/2) z >= 0   (d = -z > 0), and so on.
    const double hw = 0.5 * width, hh = 0.5 * height;
    out[0] = {k, 0, x0 - hw, 0};          // left
    out[1] = {-k, 0, hw - x1, 0};         // right
    out[2] = {0, -k, y0 - hh, 0};         // top:    ry >= y0
    out[3] = {0, k, hh - y1, 0};          // bottom: ry <= y1
    out[4] = {0, 0, -1, -near_plane};     // near:   d >= near
    out[5] = {0, 0, 1, far_plane};        // far:    d <= far
}

}  // namespace hiviz
