#include "tests/test_support.h"

#include "volume/brick_builder.h"
#include "volume/check.h"
#include "volume/volume_source.h"

#include <array>
#include <cstdio>
#include <fstream>
#include <random>
#include <unistd.h>

namespace volroam::test {

ScratchDir::ScratchDir(const std::string& name) {
  std::random_device rd;
  path_ = std::filesystem::temp_directory_path() /
          ("volroam-test-" + name + "-" + std::to_string(getpid()) + "-" + std::to_string(rd()));
  std::filesystem::create_directories(path_);
}

ScratchDir::~ScratchDir() {
  std::error_code ec;
  std::filesystem::remove_all(path_, ec);
}

CommandResult runVolroam(const std::string& args) {
  const std::string cmd = std::string(VOLROAM_BINARY) + " " + args + " 2>&1";
  CommandResult result;
  FILE* pipe = popen(cmd.c_str(), "r");
  if (!pipe) return {127, "popen failed"};
  std::array<char, 4096> buf{};
  std::size_t n = 0;
  while ((n = std::fread(buf.data(), 1, buf.size(), pipe)) > 0) result.output.append(buf.data(), n);
  const int status = pclose(pipe);
  result.exit_code = WIFEXITED(status) ? WEXITSTATUS(status) : 128;
  return result;
}

std::filesystem::path realDataDir() {
  const auto dir = std::filesystem::path(VOLROAM_SOURCE_DIR) / ".." / "shared" / "data" / "real";
  return std::filesystem::exists(dir) ? std::filesystem::canonical(dir) : std::filesystem::path{};
}

void writeFile(const std::filesystem::path& path, const std::string& bytes) {
  std::ofstream out(path, std::ios::binary);
  out.write(bytes.data(), static_cast<std::streamsize>(bytes.size()));
}

std::unique_ptr<BrickStore> phantomStore(const std::string& spec, const std::filesystem::path& file) {
  if (!std::filesystem::exists(file)) {
    auto source = openVolume(spec);
    VR_CHECK(source.ok(), ("test volume " + spec).c_str());
    VR_CHECK(buildBrickStore(**source, file).ok(), ("test store " + file.string()).c_str());
  }
  auto store = BrickStore::open(file);
  VR_CHECK(store.ok(), ("test store opens: " + file.string()).c_str());
  return std::move(store).value();
}

TransferFunction sceneTf(const std::string& name) {
  auto tf = TransferFunction::load(std::string(VOLROAM_SOURCE_DIR) + "/scenes/tf/" + name);
  VR_CHECK(tf.ok(), ("test TF " + name).c_str());
  return std::move(tf).value();
}

}  // namespace volroam::test
