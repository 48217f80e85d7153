#include "xr/head_path.h"

#include <cerrno>
#include <charconv>
#include <cstring>
#include <fstream>
#include <sstream>

namespace volroam::xr {
namespace {

constexpr std::size_t kHeadFields = 8;
constexpr std::size_t kEyeFields = 12;  // keyword + pose (7) + FOV (4)
constexpr std::size_t kFullFields = kHeadFields + 2 * kEyeFields;
constexpr const char* kHeadNames[] = {"t", "px", "py", "pz", "qx", "qy", "qz", "qw"};
constexpr const char* kEyeNames[] = {"px", "py",        "pz",         "qx",      "qy",       "qz",
                                     "qw", "angleLeft", "angleRight", "angleUp", "angleDown"};

std::vector<std::string_view> tokens(std::string_view line) {
  std::vector<std::string_view> out;
  std::size_t i = 0;
  while (i < line.size()) {
    while (i < line.size() && (line[i] == ' ' || line[i] == '\t')) ++i;
    const std::size_t start = i;
    while (i < line.size() && line[i] != ' ' && line[i] != '\t') ++i;
    if (i > start) out.push_back(line.substr(start, i - start));
  }
  return out;
}

// Parses one line's data; `where` is "file:LINE".
class LineParser {
 public:
  LineParser(const std::vector<std::string_view>& t, std::string where) : t_(t), where_(std::move(where)) {}

  Expected<double> number(std::size_t index, const std::string& field) const {
    const std::string_view s = t_[index];
    double x = 0.0;
    const auto [ptr, ec] = std::from_chars(s.data(), s.data() + s.size(), x);
    const std::string head =
        where_ + ": field " + std::to_string(index + 1) + " (" + field + "): '" + std::string(s) + "' ";
    if (ec != std::errc() || ptr != s.data() + s.size()) return makeError(head + "is not a number");
    if (!std::isfinite(x)) return makeError(head + "is not a finite number");
    return x;
  }

  // Seven numbers px py pz qx qy qz qw from `first`; the quaternion checked and normalised.
  Expected<Pose> pose(std::size_t first, const std::string& prefix, const char* const* names) const {
    double v[7];
    for (std::size_t k = 0; k < 7; ++k) {
      VR_TRY(v[k], number(first + k, prefix + names[k]));
    }
    glm::dquat q(v[6], v[3], v[4], v[5]);
    const double len = glm::length(q);
    if (std::abs(len - 1.0) > kQuaternionTolerance) {
      std::ostringstream msg;
      msg << where_ << ": " << (prefix.empty() ? "head" : prefix.substr(0, prefix.size() - 1))
          << " quaternion (qx qy qz qw) has length " << len << ", want 1 within " << kQuaternionTolerance;
      return makeError(msg.str());
    }
    if (std::abs(len - 1.0) > 1e-12) q /= len;
    return Pose{{v[0], v[1], v[2]}, q};
  }

  Expected<EyeSample> eye(std::size_t keyword, const std::string& side) const {
    const std::string prefix = side + ".";
    VR_TRY(const Pose p, pose(keyword + 1, prefix, kEyeNames));
    double a[4];
    for (std::size_t k = 0; k < 4; ++k) {
      VR_TRY(a[k], number(keyword + 8 + k, prefix + kEyeNames[7 + k]));
    }
    const Fov fov{a[0], a[1], a[2], a[3]};
    VR_TRY_STATUS(checkFov(fov, where_ + ": " + side + " eye"));
    return EyeSample{p, fov};
  }

 private:
  const std::vector<std::string_view>& t_;
  std::string where_;
};

Expected<HeadPathFrame> parseFrame(const std::vector<std::string_view>& t, const std::string& where) {
  if (t.size() != kHeadFields && t.size() != kFullFields)
    return makeError(where + ": " + std::to_string(t.size()) +
                     " fields, want 8 (t px py pz qx qy qz qw) or 32 (the same, then 'left' and 'right' "
                     "each followed by px py pz qx qy qz qw angleLeft angleRight angleUp angleDown)");
  if (t.size() == kFullFields && (t[kHeadFields] != "left" || t[kHeadFields + kEyeFields] != "right"))
    return makeError(where + ": field 9 must be 'left' and field 21 'right' (found '" +
                     std::string(t[kHeadFields]) + "' and '" + std::string(t[kHeadFields + kEyeFields]) +
                     "')");
  const LineParser p(t, where);
  HeadPathFrame frame;
  VR_TRY(frame.time, p.number(0, kHeadNames[0]));
  VR_TRY(frame.head, p.pose(1, "", kHeadNames + 1));
  if (t.size() == kFullFields) {
    VR_TRY(const EyeSample left, p.eye(kHeadFields, "left"));
    VR_TRY(const EyeSample right, p.eye(kHeadFields + kEyeFields, "right"));
    frame.eyes = std::array<EyeSample, 2>{left, right};
  }
  return frame;
}

Status checkHeader(const std::vector<std::string_view>& t, const std::string& where) {
  if (t.empty() || t[0] != kHeadPathMagic)
    return makeError(where + ": expected the header line '" + headPathHeader() + "' before any data");
  if (t.size() != 2 || t[1] != std::to_string(kHeadPathVersion))
    return makeError(where + ": unsupported head-path version '" +
                     (t.size() > 1 ? std::string(t[1]) : std::string()) + "' (this build reads version " +
                     std::to_string(kHeadPathVersion) + ")");
  return Ok{};
}

void appendNumber(std::string& out, double x) {
  char buf[32];
  const auto [ptr, ec] = std::to_chars(buf, buf + sizeof buf, x);
  VR_CHECK(ec == std::errc(), "to_chars of a double");
  out.append(buf, ptr);
}

void appendPose(std::string& out, const Pose& p) {
  for (const double x : {p.position.x, p.position.y, p.position.z, p.orientation.x, p.orientation.y,
                         p.orientation.z, p.orientation.w}) {
    out += ' ';
    appendNumber(out, x);
  }
}

bool finite(const Pose& p) {
  const glm::dvec3& x = p.position;
  const glm::dquat& q = p.orientation;
  for (const double v : {x.x, x.y, x.z, q.x, q.y, q.z, q.w})
    if (!std::isfinite(v)) return false;
  return true;
}

bool finite(const HeadPathFrame& f) {
  bool ok = std::isfinite(f.time) && finite(f.head);
  if (f.eyes)
    for (const EyeSample& s : *f.eyes)
      ok = ok && finite(s.pose) && std::isfinite(s.fov.angle_left) && std::isfinite(s.fov.angle_right) &&
           std::isfinite(s.fov.angle_up) && std::isfinite(s.fov.angle_down);
  return ok;
}

}  // namespace

std::string headPathHeader() { return std::string(kHeadPathMagic) + " " + std::to_string(kHeadPathVersion); }

Expected<HeadPath> parseHeadPath(std::string_view text, const std::string& name) {
  HeadPath path;
  path.name = name;
  bool header_seen = false;
  std::size_t line_no = 0, last_time_line = 0;
  std::size_t pos = 0;
  while (pos < text.size()) {
    std::size_t end = text.find('\n', pos);
    if (end == std::string_view::npos) end = text.size();
    std::string_view line = text.substr(pos, end - pos);
    pos = end + 1;
    ++line_no;
    if (!line.empty() && line.back() == '\r') line.remove_suffix(1);
    if (const std::size_t hash = line.find('#'); hash != std::string_view::npos) line = line.substr(0, hash);
    const std::vector<std::string_view> t = tokens(line);
    if (t.empty()) continue;
    const std::string where = name + ":" + std::to_string(line_no);
    if (!header_seen) {
      VR_TRY_STATUS(checkHeader(t, where));
      header_seen = true;
      continue;
    }
    VR_TRY(HeadPathFrame frame, parseFrame(t, where));
    if (!path.frames.empty() && frame.time < path.frames.back().time) {
      std::ostringstream msg;
      msg << where << ": time " << frame.time << " s goes backwards (line " << last_time_line << " has "
          << path.frames.back().time << " s)";
      return makeError(msg.str());
    }
    last_time_line = line_no;
    path.frames.push_back(std::move(frame));
  }
  if (!header_seen) return makeError(name + ": empty head path (no header line '" + headPathHeader() + "')");
  if (path.frames.empty()) return makeError(name + ": the head path has no frames");
  return path;
}

Expected<HeadPath> loadHeadPath(const std::filesystem::path& file) {
  std::ifstream in(file, std::ios::binary);
  if (!in) return makeError(file.string() + ": cannot open head path: " + std::strerror(errno));
  std::ostringstream buffer;
  buffer << in.rdbuf();
  if (in.bad()) return makeError(file.string() + ": read error");
  return parseHeadPath(buffer.str(), file.string());
}

std::string formatHeadPathFrame(const HeadPathFrame& frame) {
  std::string out;
  appendNumber(out, frame.time);
  appendPose(out, frame.head);
  if (frame.eyes) {
    const char* sides[] = {"left", "right"};
    for (int e = 0; e < 2; ++e) {
      const EyeSample& s = (*frame.eyes)[e];
      out += ' ';
      out += sides[e];
      appendPose(out, s.pose);
      for (const double a : {s.fov.angle_left, s.fov.angle_right, s.fov.angle_up, s.fov.angle_down}) {
        out += ' ';
        appendNumber(out, a);
      }
    }
  }
  return out;
}

// ---- HeadPathWriter ----

Expected<HeadPathWriter> HeadPathWriter::create(const std::filesystem::path& file,
                                                const HeadPathWriterOptions& options) {
  if (options.flush_every_frames < 1)
    return makeError(file.string() + ": head-path writer: flush_every_frames must be at least 1");
  std::FILE* f = std::fopen(file.c_str(), "wb");
  if (!f) return makeError(file.string() + ": cannot create head path: " + std::strerror(errno));
  HeadPathWriter writer(f, file, options);
  std::string header = headPathHeader() + "\n";
  std::istringstream comment(options.comment);
  for (std::string line; std::getline(comment, line);) header += "# " + line + "\n";
  VR_TRY_STATUS(writer.writeLine(header));
  VR_TRY_STATUS(writer.flush());
  return writer;
}

HeadPathWriter::HeadPathWriter(HeadPathWriter&& other) noexcept
    : file_(std::exchange(other.file_, nullptr)),
      path_(std::move(other.path_)),
      options_(std::move(other.options_)),
      frames_(other.frames_),
      since_flush_(other.since_flush_),
      last_time_(other.last_time_) {}

HeadPathWriter& HeadPathWriter::operator=(HeadPathWriter&& other) noexcept {
  if (this != &other) {
    (void)close();
    file_ = std::exchange(other.file_, nullptr);
    path_ = std::move(other.path_);
    options_ = std::move(other.options_);
    frames_ = other.frames_;
    since_flush_ = other.since_flush_;
    last_time_ = other.last_time_;
  }
  return *this;
}

HeadPathWriter::~HeadPathWriter() { (void)close(); }

Status HeadPathWriter::writeLine(const std::string& line) {
  VR_CHECK(file_ != nullptr, "HeadPathWriter used after close()");
  if (std::fwrite(line.data(), 1, line.size(), file_) != line.size())
    return makeError(path_.string() + ": write error: " + std::strerror(errno));
  return Ok{};
}

Status HeadPathWriter::append(const HeadPathFrame& frame) {
  if (!finite(frame))
    return makeError(path_.string() + ": frame " + std::to_string(frames_ + 1) + " has a non-finite number");
  if (last_time_ && frame.time < *last_time_) {
    std::ostringstream msg;
    msg << path_.string() << ": frame " << frames_ + 1 << " at " << frame.time
        << " s goes backwards (previous " << *last_time_ << " s)";
    return makeError(msg.str());
  }
  VR_TRY_STATUS(writeLine(formatHeadPathFrame(frame) + "\n"));
  last_time_ = frame.time;
  ++frames_;
  if (++since_flush_ >= std::size_t(options_.flush_every_frames)) return flush();
  return Ok{};
}

Status HeadPathWriter::flush() {
  VR_CHECK(file_ != nullptr, "HeadPathWriter used after close()");
  since_flush_ = 0;
  if (std::fflush(file_) != 0) return makeError(path_.string() + ": write error: " + std::strerror(errno));
  return Ok{};
}

Status HeadPathWriter::close() {
  if (!file_) return Ok{};
  const bool flushed = std::fflush(file_) == 0;
  const bool closed = std::fclose(file_) == 0;
  file_ = nullptr;
  if (!flushed || !closed) return makeError(path_.string() + ": write error: " + std::strerror(errno));
  return Ok{};
}

// ---- ReplayPoseSource ----

ReplayPoseSource::ReplayPoseSource(HeadPath path, ReplaySettings settings)
    : path_(std::move(path)), settings_(std::move(settings)) {}

Expected<std::optional<FrameViews>> ReplayPoseSource::next() {
  if (next_ >= path_.frames.size()) return std::optional<FrameViews>();
  const HeadPathFrame& f = path_.frames[next_++];
  FrameViews views = framesFromHead(f.time, f.head, settings_.fov, settings_.projection, settings_.ipd);
  if (f.eyes)
    for (int e = 0; e < 2; ++e)
      views.eyes[e] = makeEyeView((*f.eyes)[e].pose, (*f.eyes)[e].fov, settings_.projection);
  views.frame_budget_ms = settings_.frame_budget_ms;
  views.pose_valid = true;
  return std::optional<FrameViews>(std::move(views));
}

std::string ReplayPoseSource::describe() const {
  const double duration = path_.frames.empty() ? 0.0 : path_.frames.back().time - path_.frames.front().time;
  std::ostringstream out;
  out.setf(std::ios::fixed);
  out.precision(1);
  out << "head path " << path_.name << " (" << path_.frames.size() << " frames, " << duration << " s)";
  return out.str();
}

}  // namespace volroam::xr
