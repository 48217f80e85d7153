// Shared by the commands that take a volume INPUT: the raw-data flags and opening the input
// (a procedural spec, a NRRD/NIfTI/raw file) or a brick store.
#pragma once

#include <filesystem>
#include <memory>
#include <string>

#include <CLI/CLI.hpp>

#include "volume/brick_store.h"
#include "volume/volume_source.h"

namespace volroam::app {

struct RawFlags {
  std::string dims;     // "X,Y,Z"
  std::string type = "uint16";
  std::string endian = "little";
  std::string spacing;  // "a,b,c"
  std::uint64_t header_bytes = 0;
};

void addRawFlags(CLI::App& cmd, RawFlags& flags);
Expected<RawOptions> toRawOptions(const RawFlags& flags);
Expected<std::unique_ptr<VolumeSource>> openInput(const std::string& input, const RawFlags& flags);

// The brick store at `cache_file`, built from `input` first when it is missing or unreadable
// (then "preprocessed INPUT into FILE" goes to stderr, with a progress line on a terminal).
Expected<std::unique_ptr<BrickStore>> openCachedStore(const std::string& input, const RawFlags& flags,
                                                      const std::filesystem::path& cache_file,
                                                      bool rebuild = false);

// "WxH" pixels per eye, 8 <= W, H <= 4096; the error names the --size flag.
Expected<std::pair<std::uint32_t, std::uint32_t>> parsePixelSize(const std::string& text);

// True when `path` is a file starting with the brick store magic.
bool isBrickStore(const std::string& path);

// Progress on stderr: one line rewritten in place on a terminal ("\rpreprocess: bricks  42%");
// otherwise (a log, a pipe) a line of its own at each tenth and each new phase
// ("preprocess: bricks 40%"), so long runs under nohup or CI show where they are.
class ProgressLine {
 public:
  explicit ProgressLine(std::string label);
  ~ProgressLine();
  void update(double fraction, const char* phase);

 private:
  std::string label_;
  bool terminal_;
  int last_percent_ = -1;
  std::string phase_;  // not a terminal: the phase of the last line
};

// Built-in assets (default TF, scenes) live in the source tree's scenes/ folder.
std::string scenesDir();

}  // namespace volroam::app
