// `volroam bench preprocess`: throughput and peak RSS of building a brick store from 16-bit
// procedural inputs. Each size runs in a child process, so its peak RSS is its own.
#include <cstdio>
#include <filesystem>
#include <sstream>
#include <unistd.h>

#include "app/bench_util.h"
#include "app/command.h"
#include "volume/brick_builder.h"
#include "volume/procedural.h"

namespace volroam::app {
namespace {

struct BenchPreprocessOptions {
  std::string json;
  std::vector<std::uint32_t> sizes{256, 1024};
  std::string generator = "angio";
  std::string dir = std::filesystem::temp_directory_path().string();
  bool raw = false;  // preprocess from a raw uint16 file written first (the streamed file path)
};

struct CaseResult {
  BuildStats stats;
  double peak_rss_mb = 0;
};

// Writes the generator's volume to a raw little-endian uint16 file, slab by slab.
Status writeRaw(const std::string& spec, const std::filesystem::path& path) {
  VR_TRY(auto source, openVolume(spec));
  const VolumeInfo& info = source->info();
  const std::size_t slice = std::size_t(info.dims.x) * info.dims.y;
  std::vector<Scalar> buffer(slice * 16);
  std::FILE* f = std::fopen(path.c_str(), "wb");
  if (!f) return makeError(path.string() + ": cannot create");
  for (std::uint32_t z = 0; z < info.dims.z; z += 16) {
    const std::uint32_t n = std::min<std::uint32_t>(16, info.dims.z - z);
    VR_TRY_STATUS(source->readSlices(z, n, buffer.data()));
    if (std::fwrite(buffer.data(), sizeof(Scalar), slice * n, f) != slice * n) {
      std::fclose(f);
      return makeError(path.string() + ": write failed");
    }
  }
  std::fclose(f);
  return Ok{};
}

// Runs one build in a child (runInChild), so that its peak RSS is its own.
Expected<CaseResult> runCase(const std::string& spec, const RawOptions& raw, const std::filesystem::path& out) {
  VR_TRY(ChildResult child, runInChild([&]() -> nlohmann::json {
           auto source = openVolume(spec, raw);
           if (!source) return {{"error", source.error().message}};
           auto stats = buildBrickStore(**source, out);
           if (!stats) return {{"error", stats.error().message}};
           return {{"input_bytes", stats->input_bytes}, {"store_bytes", stats->store_bytes},
                   {"nodes", stats->nodes}, {"levels", stats->levels},
                   {"pass1_s", stats->pass1_seconds}, {"pass2_s", stats->pass2_seconds}};
         }));
  const nlohmann::json& j = child.json;
  CaseResult r;
  r.peak_rss_mb = double(child.usage.ru_maxrss) / 1024.0;  // KiB -> MiB
  r.stats.input_bytes = j["input_bytes"];
  r.stats.store_bytes = j["store_bytes"];
  r.stats.nodes = j["nodes"];
  r.stats.levels = j["levels"];
  r.stats.pass1_seconds = j["pass1_s"];
  r.stats.pass2_seconds = j["pass2_s"];
  return r;
}

int runBench(const BenchPreprocessOptions& o) {
  nlohmann::json report;
  report["benchmark"] = "preprocess";
  report["machine"] = machineDescription();
  report["command"] = commandLine();
  report["cases"] = nlohmann::json::array();
  std::printf("volroam bench preprocess on %s\ncommand: %s\n\n", machineDescription().c_str(), commandLine().c_str());
  std::printf("%-18s %9s %9s %8s %8s %8s %10s %10s\n", "input", "input MB", "store MB", "pass1 s",
              "pass2 s", "total s", "MB/s", "peak RSS MB");
  for (std::uint32_t size : o.sizes) {
    std::string spec = o.generator + ":" + std::to_string(size);
    const auto base = std::filesystem::path(o.dir) / ("volroam-bench-" + std::to_string(::getpid()));
    const auto out = base.string() + ".vrs";
    RawOptions raw;
    if (o.raw) {
      const std::string raw_path = base.string() + ".raw";
      if (auto s = writeRaw(spec, raw_path); !s) return fail(s.error().message);
      raw.dims = glm::u32vec3(size);
      raw.type = RawType::UInt16;
      spec = raw_path;
    }
    const auto result = runCase(spec, raw, out);
    std::filesystem::remove(out);
    if (o.raw) std::filesystem::remove(spec);
    if (o.raw) spec = "raw uint16 " + std::to_string(size) + "^3";
    if (!result) {  // the input's own errors name it already (openVolume: "angio:0: ...")
      const std::string& m = result.error().message;
      return fail(m.rfind(spec + ":", 0) == 0 ? m : spec + ": " + m);
    }
    const CaseResult& r = result.value();
    const double total = r.stats.pass1_seconds + r.stats.pass2_seconds;
    const double mbps = double(r.stats.input_bytes) / 1e6 / total;
    std::printf("%-18s %9.1f %9.1f %8.2f %8.2f %8.2f %10.1f %10.1f\n", spec.c_str(),
                double(r.stats.input_bytes) / 1e6, double(r.stats.store_bytes) / 1e6,
                r.stats.pass1_seconds, r.stats.pass2_seconds, total, mbps, r.peak_rss_mb);
    std::fflush(stdout);
    report["cases"].push_back({{"input", spec}, {"input_bytes", r.stats.input_bytes},
                               {"store_bytes", r.stats.store_bytes}, {"nodes", r.stats.nodes},
                               {"levels", r.stats.levels}, {"pass1_s", r.stats.pass1_seconds},
                               {"pass2_s", r.stats.pass2_seconds}, {"throughput_mb_s", mbps},
                               {"peak_rss_mib", r.peak_rss_mb}});
  }
  if (!o.json.empty())
    if (auto s = writeJsonAtomically(o.json, report); !s) return fail(s.error().message);
  return 0;
}

const BenchRegistrar reg("preprocess", [](CLI::App& bench, int& exit_code) {
  auto o = std::make_shared<BenchPreprocessOptions>();
  CLI::App* cmd = bench.add_subcommand("preprocess", "Preprocessing throughput (MB/s) and peak RSS per input size");
  cmd->add_option("--json", o->json, "Write the results as JSON");
  cmd->add_option("--sizes", o->sizes, "Cube edges of the 16-bit procedural inputs")->delimiter(',')->capture_default_str();
  cmd->add_option("--generator", o->generator, "Procedural generator")->capture_default_str();
  cmd->add_option("--dir", o->dir, "Folder for the temporary stores")->capture_default_str();
  cmd->add_flag("--raw", o->raw, "Write each input to a raw uint16 file first and preprocess that file");
  cmd->callback([o, &exit_code] { exit_code = runBench(*o); });
});

}  // namespace
}  // namespace volroam::app
