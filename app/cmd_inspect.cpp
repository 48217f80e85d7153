// `volroam inspect STORE|INPUT [--tf TF.json]`: what a store or an input holds.
#include <cstdio>
#include <filesystem>
#include <unistd.h>

#include "app/command.h"
#include "app/inspection.h"
#include "app/volume_input.h"
#include "volume/brick_builder.h"

namespace volroam::app {
namespace {

struct InspectOptions {
  std::string input, tf;
  std::uint32_t brick = kDefaultBrickSize;
  RawFlags raw;
};

int inspectStore(const std::string& path, const InspectOptions& o) {
  auto store = BrickStore::open(path);
  if (!store) return fail(store.error().message);
  std::optional<TransferFunction> tf;
  if (!o.tf.empty()) {
    auto t = TransferFunction::load(o.tf);
    if (!t) return fail(t.error().message);
    tf = std::move(t).value();
  }
  printInspection(stdout, **store, tf ? &*tf : nullptr, std::filesystem::path(o.tf).filename().string());
  return 0;
}

int runInspect(const InspectOptions& o) {
  if (isBrickStore(o.input)) return inspectStore(o.input, o);
  // An input (not a store): node ranges and histograms need the octree, so build it into a
  // temporary store first (inspecting a large input costs as much as preprocessing it).
  auto source = openInput(o.input, o.raw);
  if (!source) return fail(source.error().message);
  const auto temp = std::filesystem::temp_directory_path() /
                    ("volroam-inspect-" + std::to_string(::getpid()) + ".vrs");
  BuildOptions build;
  build.brick_size = o.brick;
  ProgressLine progress("inspect");
  build.progress = [&](double f, const char* phase) { progress.update(f, phase); };
  auto stats = buildBrickStore(**source, temp, build);
  if (!stats) return fail(stats.error().message);
  std::printf("input       %s (not a brick store: inspected through a temporary one)\n", o.input.c_str());
  const int code = inspectStore(temp.string(), o);
  std::filesystem::remove(temp);
  return code;
}

const CommandRegistrar reg("inspect", [](CLI::App& root, int& exit_code) {
  auto o = std::make_shared<InspectOptions>();
  CLI::App* cmd = root.add_subcommand("inspect", "Print what a brick store or a volume input holds");
  cmd->add_option("input", o->input, "Brick store, volume file or generator spec")->required();
  cmd->add_option("--tf", o->tf, "Transfer function JSON: also count transparent nodes");
  cmd->add_option("--brick", o->brick, "Brick edge for an input that is not a store")->capture_default_str()->check(CLI::Range(4, 256));
  addRawFlags(*cmd, o->raw);
  cmd->callback([o, &exit_code] { exit_code = runInspect(*o); });
});

}  // namespace
}  // namespace volroam::app
