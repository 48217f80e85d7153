// `volroam demo`: the README's main job on the embedded default data. Preprocesses the default
// procedural volume (the angiography phantom) into a cached brick store and prints its
// inspection under the default transfer function.
#include <cstdio>
#include <filesystem>

#include "app/command.h"
#include "app/inspection.h"
#include "app/volume_input.h"
#include "volume/procedural.h"

namespace volroam::app {
namespace {

struct DemoOptions {
  std::uint32_t size = 256;
  std::string cache = "out";
  std::string tf;
  bool rebuild = false;
};

int runDemo(const DemoOptions& o) {
  const std::string spec = "angio:" + std::to_string(o.size);
  const std::filesystem::path store_path =
      std::filesystem::path(o.cache) / ("angio-" + std::to_string(o.size) + "-seed1-b32.vrs");
  const std::string tf_path = o.tf.empty() ? scenesDir() + "/tf/angio.json" : o.tf;
  auto tf = TransferFunction::load(tf_path);
  if (!tf) return fail(tf.error().message);

  auto store = openCachedStore(spec, {}, store_path, o.rebuild);
  if (!store) return fail(store.error().message);
  printInspection(stdout, **store, &tf.value(), std::filesystem::path(tf_path).filename().string());
  return 0;
}

const CommandRegistrar reg("demo", [](CLI::App& root, int& exit_code) {
  auto o = std::make_shared<DemoOptions>();
  CLI::App* cmd = root.add_subcommand("demo", "The main job on the built-in default data (what the README's first command runs)");
  cmd->add_option("--size", o->size, "Edge of the default angiography phantom in voxels")->capture_default_str()->check(CLI::Range(8, 2048));
  cmd->add_option("--cache", o->cache, "Folder for the cached brick store")->capture_default_str();
  cmd->add_option("--tf", o->tf, "Transfer function (default: scenes/tf/angio.json)");
  cmd->add_flag("--rebuild", o->rebuild, "Rebuild the cached store");
  cmd->callback([o, &exit_code] { exit_code = runDemo(*o); });
});

}  // namespace
}  // namespace volroam::app
