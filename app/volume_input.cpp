#include "app/volume_input.h"

#include <cstdio>
#include <cstring>
#include <fstream>
#include <sstream>
#include <vector>
#include <unistd.h>

#include "app/command.h"
#include "volume/brick_builder.h"

namespace volroam::app {
namespace {

template <class T>
Expected<std::vector<T>> parseList(const std::string& text, const char* flag, std::size_t count) {
  std::vector<T> values;
  std::stringstream ss(text);
  std::string item;
  while (std::getline(ss, item, ',')) {
    std::istringstream is(item);
    T v{};
    if (!(is >> v) || !is.eof()) return makeError(std::string(flag) + ": '" + item + "' is not a number");
    values.push_back(v);
  }
  if (values.size() != count)
    return makeError(std::string(flag) + ": expected " + std::to_string(count) + " comma-separated values, got '" + text + "'");
  return values;
}

}  // namespace

void addRawFlags(CLI::App& cmd, RawFlags& f) {
  cmd.add_option("--dims", f.dims, "Raw input: dimensions X,Y,Z");
  cmd.add_option("--type", f.type, "Raw input: uint8|uint16|int16|float32")->capture_default_str();
  cmd.add_option("--endian", f.endian, "Raw input: little|big")->capture_default_str();
  cmd.add_option("--spacing", f.spacing, "Raw input: voxel spacing a,b,c (default 1,1,1)");
  cmd.add_option("--header-bytes", f.header_bytes, "Raw input: bytes to skip at the start")->capture_default_str();
}

Expected<RawOptions> toRawOptions(const RawFlags& f) {
  RawOptions o;
  if (!f.dims.empty()) {
    VR_TRY(auto d, parseList<std::int64_t>(f.dims, "--dims", 3));
    for (auto v : d)
      if (v <= 0 || v > (1 << 20)) return makeError("--dims: each dimension must be in 1..1048576");
    o.dims = glm::u32vec3(d[0], d[1], d[2]);
  }
  if (f.type == "uint8") o.type = RawType::UInt8;
  else if (f.type == "uint16") o.type = RawType::UInt16;
  else if (f.type == "int16") o.type = RawType::Int16;
  else if (f.type == "float32") o.type = RawType::Float32;
  else return makeError("--type: unknown type '" + f.type + "' (uint8, uint16, int16, float32)");
  if (f.endian == "little") o.endian = Endian::Little;
  else if (f.endian == "big") o.endian = Endian::Big;
  else return makeError("--endian: '" + f.endian + "' is not little or big");
  if (!f.spacing.empty()) {
    VR_TRY(auto s, parseList<double>(f.spacing, "--spacing", 3));
    for (double v : s)
      if (!(v > 0.0)) return makeError("--spacing: values must be positive");
    o.spacing = {s[0], s[1], s[2]};
  }
  o.header_bytes = f.header_bytes;
  return o;
}

Expected<std::unique_ptr<VolumeSource>> openInput(const std::string& input, const RawFlags& flags) {
  VR_TRY(RawOptions raw, toRawOptions(flags));
  return openVolume(input, raw);
}

Expected<std::unique_ptr<BrickStore>> openCachedStore(const std::string& input, const RawFlags& flags,
                                                      const std::filesystem::path& cache_file,
                                                      bool rebuild) {
  if (!rebuild && std::filesystem::exists(cache_file)) {
    auto cached = BrickStore::open(cache_file);
    if (cached) return cached;
    std::fprintf(stderr, "volroam: cached store unreadable (%s); rebuilding it\n", cached.error().message.c_str());
  }
  VR_TRY(auto source, openInput(input, flags));
  std::error_code ec;
  if (cache_file.has_parent_path()) std::filesystem::create_directories(cache_file.parent_path(), ec);
  if (ec) return makeError(cache_file.parent_path().string() + ": cannot create the cache folder: " + ec.message());
  BuildOptions options;
  ProgressLine progress("preprocess " + input);
  options.progress = [&](double f, const char* phase) { progress.update(f, phase); };
  VR_TRY(BuildStats stats, buildBrickStore(*source, cache_file, options));
  std::fprintf(stderr, "volroam: preprocessed %s into %s (%.2f s)\n", input.c_str(), cache_file.c_str(),
               stats.pass1_seconds + stats.pass2_seconds);
  return BrickStore::open(cache_file);
}

Expected<std::pair<std::uint32_t, std::uint32_t>> parsePixelSize(const std::string& text) {
  unsigned w = 0, h = 0;
  char x = 0, extra = 0;
  if (std::sscanf(text.c_str(), "%u%c%u%c", &w, &x, &h, &extra) == 3 && x == 'x' && w >= 8 && h >= 8 &&
      w <= 4096 && h <= 4096)
    return std::make_pair(w, h);
  return makeError("--size: '" + text + "' is not WxH with 8 <= W, H <= 4096 (pixels per eye)");
}

bool isBrickStore(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  char magic[sizeof kStoreMagic] = {};
  return in.read(magic, sizeof magic) && std::memcmp(magic, kStoreMagic, sizeof magic) == 0;
}

bool stderrIsTerminal() { return isatty(STDERR_FILENO) != 0; }

ProgressLine::ProgressLine(std::string label) : label_(std::move(label)), terminal_(stderrIsTerminal()) {}

ProgressLine::~ProgressLine() {
  if (terminal_ && last_percent_ >= 0) std::fprintf(stderr, "\n");
}

void ProgressLine::update(double fraction, const char* phase) {
  const int percent = static_cast<int>(fraction * 100.0);
  if (terminal_) {
    if (percent == last_percent_) return;
    last_percent_ = percent;
    std::fprintf(stderr, "\r%s: %-10s %3d%%", label_.c_str(), phase, percent);
  } else {
    // A log: one line per tenth and per phase, not a carriage return per percent.
    if (percent / 10 == last_percent_ / 10 && phase_ == phase) return;
    last_percent_ = percent;
    phase_ = phase;
    std::fprintf(stderr, "%s: %s %d%%\n", label_.c_str(), phase, percent);
  }
  std::fflush(stderr);
}

std::string scenesDir() { return VOLROAM_SCENES_DIR; }

}  // namespace volroam::app
