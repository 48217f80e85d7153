// Where each frame's views come from: a PoseSource yields the head pose and both eyes' poses,
// fields of view and matrices (FrameViews). The recorded head path is one source; OpenXR and the
// desktop camera (issue 8) are others, and nothing downstream knows which one is in use.
// Conventions (issue 5, as in OpenXR): world space in metres, right-handed, y up; a pose looks down
// its -z axis; the eyes sit kEyeSeparationMetres apart along the head's x axis.
#pragma once

#include <array>
#include <cmath>
#include <optional>
#include <string>

#include <glm/gtc/quaternion.hpp>
#include <glm/mat4x4.hpp>
#include <glm/vec3.hpp>

#include "volume/expected.h"

namespace volroam::xr {

// The same values as renderer/stereo_view.h's, which predates this seam (xr may not depend on the
// renderer); the frame loop converts FrameViews into the renderer's StereoView.
inline constexpr double kEyeSeparationMetres = 0.063;
inline constexpr double kDefaultFovDegrees = 90.0;

struct Pose {
  glm::dvec3 position{0.0};
  glm::dquat orientation{1.0, 0.0, 0.0, 0.0};  // glm order: w, x, y, z; unit length
  bool operator==(const Pose&) const = default;
};

// Field of view as OpenXR's XrFovf reports it: angles in radians from the view axis, left and down
// negative for a view axis inside the field (angle_left < angle_right, angle_down < angle_up).
struct Fov {
  double angle_left = 0.0;
  double angle_right = 0.0;
  double angle_up = 0.0;
  double angle_down = 0.0;
  bool operator==(const Fov&) const = default;
};

// Symmetric field of view, `degrees` both horizontally and vertically.
Fov symmetricFov(double degrees = kDefaultFovDegrees);
// An error naming `where` when an angle is not finite, outside (-90, 90) degrees or the field is
// empty (left >= right or down >= up).
Status checkFov(const Fov& fov, const std::string& where);

enum class DepthRange {
  Standard,  // near plane -> depth 0, far plane -> 1 (what the ray caster uses today)
  Reversed,  // near plane -> depth 1, far plane -> 0 (better float precision far away)
};

struct ProjectionSettings {
  double near_metres = 0.01;
  double far_metres = 1000.0;  // may be infinite with DepthRange::Reversed
  DepthRange depth = DepthRange::Standard;
};

// Vulkan clip space from eye space for an OpenXR-style (possibly asymmetric) field of view:
// x right, y DOWN (Vulkan's framebuffer), depth in [0, 1] by `settings.depth`, w = -z_eye.
// The field's edges land on NDC -1/+1: angle_left -> x = -1, angle_right -> x = +1,
// angle_up -> y = -1 (top row), angle_down -> y = +1.
glm::dmat4 clipFromEye(const Fov& fov, const ProjectionSettings& settings = {});

glm::dmat4 worldFromPose(const Pose& pose);
glm::dmat4 poseFromWorld(const Pose& pose);

// The eye's pose from the head pose: the same orientation, offset by -ipd/2 (left, eye 0) or
// +ipd/2 (right, eye 1) along the head's x axis.
Pose eyePoseFromHead(const Pose& head, int eye, double ipd = kEyeSeparationMetres);

struct EyeView {
  glm::dmat4 eye_from_world{1.0};
  glm::dmat4 clip_from_eye{1.0};  // see clipFromEye
  Fov fov;
  glm::dvec3 position{0.0};  // world space, metres
  glm::dquat orientation{1.0, 0.0, 0.0, 0.0};
};

EyeView makeEyeView(const Pose& eye, const Fov& fov, const ProjectionSettings& settings = {});

struct FrameViews {
  double time = 0.0;  // seconds: the recorded time (replay) or the predicted display time (XR)
  Pose head;
  std::array<EyeView, 2> eyes;  // 0 = left, 1 = right
  // Set by sources that know the display period (XR: 11.1 ms at 90 Hz); otherwise the scene's.
  std::optional<double> frame_budget_ms;
  // False when tracking was lost this frame: the source repeats the last valid pose.
  bool pose_valid = true;
};

// Both eyes derived from the head pose: IPD offset along the head's x axis, one shared FOV.
FrameViews framesFromHead(double time, const Pose& head, const Fov& fov,
                          const ProjectionSettings& settings = {}, double ipd = kEyeSeparationMetres);

class PoseSource {
 public:
  virtual ~PoseSource() = default;
  // The next frame's views; an empty optional when the source has ended (a path played out, the
  // session exited); an error for a failure the user must see.
  virtual Expected<std::optional<FrameViews>> next() = 0;
  // One line for logs: "head path scenes/paths/default.path (240 frames, 8.0 s)".
  virtual std::string describe() const = 0;
};

}  // namespace volroam::xr
