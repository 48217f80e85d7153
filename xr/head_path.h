// The head-path file (docs/HEAD_PATH.md): a recorded sequence of head poses, optionally with both
// eyes' poses and fields of view as OpenXR reports them. Parsed for replay (ReplayPoseSource),
// written line by line while recording (HeadPathWriter), so a crash keeps what was recorded.
#pragma once

#include <array>
#include <cstdio>
#include <filesystem>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include "xr/pose_source.h"

namespace volroam::xr {

inline constexpr int kHeadPathVersion = 1;
inline constexpr const char* kHeadPathMagic = "volroam-head-path";
// A quaternion whose length differs from 1 by more than this is an error; smaller deviations
// (float round-off of a recording) are normalised away.
inline constexpr double kQuaternionTolerance = 1e-3;

struct EyeSample {
  Pose pose;
  Fov fov;
  bool operator==(const EyeSample&) const = default;
};

struct HeadPathFrame {
  double time = 0.0;  // seconds, never decreasing along a path
  Pose head;
  std::optional<std::array<EyeSample, 2>> eyes;  // left, right; as recorded
  bool operator==(const HeadPathFrame&) const = default;
};

struct HeadPath {
  std::vector<HeadPathFrame> frames;
  std::string name;  // the file, for messages
};

// `name` is the file name used in messages: "paths/x.path:12: field 4 (pz): 'abc' is not a number".
Expected<HeadPath> parseHeadPath(std::string_view text, const std::string& name);
Expected<HeadPath> loadHeadPath(const std::filesystem::path& file);

// One data line (no newline), numbers in shortest round-trip form, so parse(format(x)) == x.
std::string formatHeadPathFrame(const HeadPathFrame& frame);
std::string headPathHeader();  // "volroam-head-path 1"

struct HeadPathWriterOptions {
  int flush_every_frames = 30;  // 1 s at 30 fps is the most a crash can lose
  std::string comment;          // written as "# ..." lines after the header (scene, device, date)
};

// Creates (truncates) the file, writes the header, then appends one line per frame and flushes
// every N frames and on close/destruction. Rejects frames that would make an unreadable file
// (non-finite numbers, time going backwards), so what it writes always parses.
class HeadPathWriter {
 public:
  static Expected<HeadPathWriter> create(const std::filesystem::path& file,
                                         const HeadPathWriterOptions& options = {});
  HeadPathWriter(HeadPathWriter&& other) noexcept;
  HeadPathWriter& operator=(HeadPathWriter&& other) noexcept;
  HeadPathWriter(const HeadPathWriter&) = delete;
  HeadPathWriter& operator=(const HeadPathWriter&) = delete;
  ~HeadPathWriter();

  Status append(const HeadPathFrame& frame);
  Status flush();
  Status close();
  std::size_t framesWritten() const { return frames_; }

 private:
  HeadPathWriter(std::FILE* f, std::filesystem::path file, HeadPathWriterOptions options)
      : file_(f), path_(std::move(file)), options_(std::move(options)) {}
  Status writeLine(const std::string& line);

  std::FILE* file_ = nullptr;
  std::filesystem::path path_;
  HeadPathWriterOptions options_;
  std::size_t frames_ = 0;
  std::size_t since_flush_ = 0;
  std::optional<double> last_time_;
};

struct ReplaySettings {
  double ipd = kEyeSeparationMetres;  // for frames without per-eye data
  Fov fov = symmetricFov();           // for frames without per-eye data
  ProjectionSettings projection;
  std::optional<double> frame_budget_ms;  // passed through in FrameViews
};

// Plays a path one frame per line, keeping the recorded times; both eyes from the per-eye data
// when the line has it, else from the head pose with `ipd` and `fov`.
class ReplayPoseSource final : public PoseSource {
 public:
  explicit ReplayPoseSource(HeadPath path, ReplaySettings settings = {});
  Expected<std::optional<FrameViews>> next() override;
  std::string describe() const override;
  std::size_t frameCount() const { return path_.frames.size(); }

 private:
  HeadPath path_;
  ReplaySettings settings_;
  std::size_t next_ = 0;
};

}  // namespace volroam::xr
