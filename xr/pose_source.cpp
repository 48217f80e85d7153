#include "xr/pose_source.h"

#include <numbers>

#include <glm/gtc/matrix_transform.hpp>

namespace volroam::xr {

Fov symmetricFov(double degrees) {
  const double half = 0.5 * degrees * std::numbers::pi / 180.0;
  return Fov{-half, half, half, -half};
}

Status checkFov(const Fov& fov, const std::string& where) {
  const double limit = 0.5 * std::numbers::pi;
  for (const double a : {fov.angle_left, fov.angle_right, fov.angle_up, fov.angle_down})
    if (!std::isfinite(a) || a <= -limit || a >= limit)
      return makeError(where + ": field-of-view angles must be finite radians inside (-pi/2, pi/2)");
  if (fov.angle_left >= fov.angle_right)
    return makeError(where + ": angleLeft must be smaller than angleRight");
  if (fov.angle_down >= fov.angle_up) return makeError(where + ": angleDown must be smaller than angleUp");
  return Ok{};
}

glm::dmat4 clipFromEye(const Fov& fov, const ProjectionSettings& settings) {
  const double l = std::tan(fov.angle_left), r = std::tan(fov.angle_right);
  const double u = std::tan(fov.angle_up), d = std::tan(fov.angle_down);
  const double n = settings.near_metres, f = settings.far_metres;
  // Depth row: z_clip = a * z_eye + b with w = -z_eye.
  double a = 0.0, b = 0.0;
  if (settings.depth == DepthRange::Standard) {
    a = std::isinf(f) ? -1.0 : f / (n - f);
    b = std::isinf(f) ? -n : f * n / (n - f);
  } else {
    a = std::isinf(f) ? 0.0 : n / (f - n);
    b = std::isinf(f) ? n : f * n / (f - n);
  }
  glm::dmat4 m(0.0);  // glm is column-major: m[column][row]
  m[0][0] = 2.0 / (r - l);
  m[2][0] = (r + l) / (r - l);
  m[1][1] = -2.0 / (u - d);  // y down
  m[2][1] = -(u + d) / (u - d);
  m[2][2] = a;
  m[3][2] = b;
  m[2][3] = -1.0;
  return m;
}

glm::dmat4 worldFromPose(const Pose& pose) {
  return glm::translate(glm::dmat4(1.0), pose.position) * glm::mat4_cast(pose.orientation);
}

glm::dmat4 poseFromWorld(const Pose& pose) {
  const glm::dquat inv = glm::conjugate(pose.orientation);
  return glm::mat4_cast(inv) * glm::translate(glm::dmat4(1.0), -pose.position);
}

Pose eyePoseFromHead(const Pose& head, int eye, double ipd) {
  const double offset = (eye == 0 ? -0.5 : 0.5) * ipd;
  return Pose{head.position + head.orientation * glm::dvec3(offset, 0.0, 0.0), head.orientation};
}

EyeView makeEyeView(const Pose& eye, const Fov& fov, const ProjectionSettings& settings) {
  return EyeView{poseFromWorld(eye), clipFromEye(fov, settings), fov, eye.position, eye.orientation};
}

FrameViews framesFromHead(double time, const Pose& head, const Fov& fov, const ProjectionSettings& settings,
                          double ipd) {
  FrameViews views;
  views.time = time;
  views.head = head;
  for (int e = 0; e < 2; ++e) views.eyes[e] = makeEyeView(eyePoseFromHead(head, e, ipd), fov, settings);
  return views;
}

}  // namespace volroam::xr
