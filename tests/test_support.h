// Shared helpers for the tests: scratch folders, running the volroam binary, shared data paths.
#pragma once

#include <filesystem>
#include <memory>
#include <string>

#include "volume/brick_store.h"
#include "volume/transfer_function.h"

namespace volroam::test {

// A fresh, empty folder under the build tree's temp dir, removed at destruction.
class ScratchDir {
 public:
  explicit ScratchDir(const std::string& name);
  ~ScratchDir();
  ScratchDir(const ScratchDir&) = delete;
  ScratchDir& operator=(const ScratchDir&) = delete;
  const std::filesystem::path& path() const { return path_; }
  std::filesystem::path operator/(const std::string& leaf) const { return path_ / leaf; }

 private:
  std::filesystem::path path_;
};

struct CommandResult {
  int exit_code = 0;
  std::string output;  // stdout and stderr together
};

// Runs `volroam ARGS` (shell syntax) and captures its output.
CommandResult runVolroam(const std::string& args);

// ../shared/data/real relative to the project root, or empty when absent.
std::filesystem::path realDataDir();

void writeFile(const std::filesystem::path& path, const std::string& bytes);

// The brick store of a procedural volume (`spec` as openVolume takes it, e.g. "head:32") at
// `file`, built there first unless it exists; a failure ends the test binary with its reason.
std::unique_ptr<BrickStore> phantomStore(const std::string& spec, const std::filesystem::path& file);

// scenes/tf/NAME of the source tree; a failure ends the test binary with its reason.
TransferFunction sceneTf(const std::string& name);

}  // namespace volroam::test
