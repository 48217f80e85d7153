#include "renderer/stereo_view.h"

#include <algorithm>
#include <charconv>
#include <cmath>
#include <vector>

#include <glm/gtc/matrix_transform.hpp>

namespace volroam {

Expected<Pose> parsePose(const std::string& text) {
  std::vector<double> v;
  std::size_t start = 0;
  while (start <= text.size()) {
    const std::size_t comma = std::min(text.find(',', start), text.size());
    const std::string part = text.substr(start, comma - start);
    double x = 0.0;
    const auto [ptr, ec] = std::from_chars(part.data(), part.data() + part.size(), x);
    if (part.empty() || ec != std::errc() || ptr != part.data() + part.size() || !std::isfinite(x))
      return makeError("--pose: '" + text + "' is not x,y,z,qx,qy,qz,qw (bad number '" + part + "')");
    v.push_back(x);
    start = comma + 1;
  }
  if (v.size() != 7)
    return makeError("--pose: '" + text + "' has " + std::to_string(v.size()) +
                     " numbers, want 7: x,y,z,qx,qy,qz,qw");
  const glm::dquat q(v[6], v[3], v[4], v[5]);
  const double len = glm::length(q);
  if (len < 1e-9) return makeError("--pose: the quaternion is zero");
  return Pose{{v[0], v[1], v[2]}, q / len};
}

StereoView stereoView(const Pose& head, double aspect, double fov_degrees, double ipd) {
  glm::dmat4 projection = glm::perspectiveRH_ZO(glm::radians(fov_degrees), aspect, kNearMetres, 1000.0);
  projection[1][1] *= -1.0;  // Vulkan: y down in clip space
  const glm::dmat4 world_from_head = glm::translate(glm::dmat4(1.0), head.position) * glm::mat4_cast(head.orientation);
  StereoView view;
  for (int e = 0; e < 2; ++e) {
    const double offset = (e == 0 ? -0.5 : 0.5) * ipd;
    const glm::dmat4 world_from_eye = world_from_head * glm::translate(glm::dmat4(1.0), {offset, 0.0, 0.0});
    view.eye[e].eye_from_world = glm::inverse(world_from_eye);
    view.eye[e].clip_from_eye = projection;
  }
  return view;
}

glm::dmat4 worldFromVoxel(const VolumeInfo& info) {
  const glm::dvec3 extent = glm::dvec3(info.dims) * info.spacing;
  const double scale = 1.0 / std::max({extent.x, extent.y, extent.z});
  glm::dmat4 m = glm::scale(glm::dmat4(1.0), glm::dvec3(scale));
  m = glm::translate(m, -0.5 * extent);
  return glm::scale(m, info.spacing);
}

glm::dvec3 pointOfInterest(const Pose& head, const VolumeInfo& info) {
  const glm::dmat4 voxel_from_world = glm::inverse(worldFromVoxel(info));
  const glm::dvec3 o = glm::dvec3(voxel_from_world * glm::dvec4(head.position, 1.0));
  const glm::dvec3 forward = glm::dvec3(voxel_from_world * glm::dvec4(head.orientation * glm::dvec3(0, 0, -1), 0.0));
  const glm::dvec3 dims(info.dims);
  const glm::dvec3 inside = glm::clamp(o, glm::dvec3(0.0), dims);
  if (inside == o) return o;
  double t0 = 0.0, t1 = 1e300;
  for (int a = 0; a < 3; ++a) {
    if (std::abs(forward[a]) < 1e-12) {
      if (o[a] < 0.0 || o[a] > dims[a]) t1 = -1.0;
      continue;
    }
    double ta = (0.0 - o[a]) / forward[a], tb = (dims[a] - o[a]) / forward[a];
    if (ta > tb) std::swap(ta, tb);
    t0 = std::max(t0, ta);
    t1 = std::min(t1, tb);
  }
  if (t0 <= t1) return glm::clamp(o + forward * t0, glm::dvec3(0.0), dims);
  return inside;
}

}  // namespace volroam
