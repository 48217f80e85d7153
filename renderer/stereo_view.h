// Views of a stereo frame. Conventions (issue 5, as in OpenXR): world space in metres,
// right-handed, y up; a pose looks down its -z axis; the eyes sit 0.063 m apart along the pose's
// x axis; a store without a scene is centred at the origin with its longest side 1 m.
#pragma once

#include <array>
#include <string>

#include <glm/gtc/quaternion.hpp>
#include <glm/mat4x4.hpp>
#include <glm/vec3.hpp>

#include "volume/expected.h"
#include "volume/volume_source.h"

namespace volroam {

inline constexpr double kDefaultIpdMetres = 0.063;
inline constexpr double kDefaultFovDegrees = 90.0;
inline constexpr double kNearMetres = 0.01;

struct Pose {
  glm::dvec3 position{0.0};
  glm::dquat orientation{1.0, 0.0, 0.0, 0.0};  // w, x, y, z
};

// "x,y,z,qx,qy,qz,qw" (quaternion normalised; an error for a zero quaternion or bad numbers).
Expected<Pose> parsePose(const std::string& text);

struct EyeView {
  glm::dmat4 eye_from_world{1.0};
  glm::dmat4 clip_from_eye{1.0};  // Vulkan clip space: depth [0,1], y down
};

struct StereoView {
  std::array<EyeView, 2> eye;  // left, right
};

// Symmetric perspective with `fov_degrees` vertical field of view and the width/height aspect.
StereoView stereoView(const Pose& head, double aspect, double fov_degrees = kDefaultFovDegrees,
                      double ipd = kDefaultIpdMetres);

// The volume's finest-voxel coordinates [0, dims] to world: centred at the origin, the longest
// physical side 1 m, voxel axes along world x, y, z.
glm::dmat4 worldFromVoxel(const VolumeInfo& info);

// The point of interest for the cut: where the gaze ray (the pose's -z) first meets the volume
// box, the pose itself when inside it, else the box point closest to the pose; voxel units.
glm::dvec3 pointOfInterest(const Pose& head, const VolumeInfo& info);

}  // namespace volroam
