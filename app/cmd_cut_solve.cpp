// `volroam cut-solve TREE.json --method naive|improved|improved-net|improved-upload|ours|lagrangian|optimal`: one cut update on
// a tree given as JSON (node errors E(b), resident flags, start cut, budgets), so anyone can
// drive and check the solvers without a volume. Prints one JSON object on stdout.
#include <algorithm>
#include <cstdio>
#include <fstream>
#include <sstream>

#include <nlohmann/json.hpp>

#include "app/command.h"
#include "volume/cut_update.h"
#include "volume/optimal_cut.h"

namespace volroam::app {
namespace {

struct SolveOptions {
  std::string tree;
  std::string method = "improved";
};

Expected<nlohmann::json> readJson(const std::string& path) {
  std::ifstream in(path);
  if (!in) return makeError(path + ": cannot open");
  std::stringstream ss;
  ss << in.rdbuf();
  nlohmann::json j = nlohmann::json::parse(ss.str(), nullptr, /*allow_exceptions=*/false);
  if (j.is_discarded()) return makeError(path + ": not valid JSON");
  return j;
}

struct Solution {
  std::vector<std::uint32_t> cut;
  double error = 0.0;
  std::uint32_t uploads = 0;
};

Expected<Solution> solveGreedy(CutProblem& prob, CutPriority priority) {
  CutUpdateOptions options;
  options.priority = priority;
  CutUpdater up(prob.tree, options);
  VR_TRY_STATUS(up.setCut(prob.start_cut));
  const CutBudgets budgets{prob.budget_bricks, prob.budget_uploads};
  const CutDelta delta = up.update({}, budgets);
  if (up.lastStats().forced_uploads > 0 || up.cut().size() > prob.budget_bricks)
    return makeError("the " + std::string(priorityName(priority)) +
                     " method cannot bring the start cut within the budgets (it needs " +
                     std::to_string(delta.uploads.size()) + " uploads)");
  return Solution{up.cut(), up.lastStats().output_error, static_cast<std::uint32_t>(delta.uploads.size())};
}

int runSolve(const SolveOptions& o) {
  auto j = readJson(o.tree);
  if (!j) return fail(j.error().message);
  auto prob = parseCutProblem(*j);
  if (!prob) return fail(o.tree + ": " + prob.error().message);
  Solution s;
  if (o.method == "optimal") {
    auto opt = optimalCut(prob->tree, {}, {prob->budget_bricks, prob->budget_uploads});
    if (!opt) return fail(o.tree + ": " + opt.error().message);
    s = {opt->cut, opt->error, opt->uploads};
  } else {
    auto priority = parsePriority(o.method);
    if (!priority) return fail(priority.error().message);
    auto g = solveGreedy(*prob, *priority);
    if (!g) return fail(o.tree + ": " + g.error().message);
    s = std::move(g).value();
  }
  std::vector<std::int64_t> ids;
  for (std::uint32_t b : s.cut) ids.push_back(prob->external_id[b]);
  std::sort(ids.begin(), ids.end());
  nlohmann::ordered_json out = {{"method", o.method}, {"cut", ids}, {"error", s.error},
                        {"bricks", ids.size()}, {"uploads", s.uploads}};
  std::printf("%s\n", out.dump().c_str());
  return 0;
}

const CommandRegistrar reg("cut-solve", [](CLI::App& root, int& exit_code) {
  auto o = std::make_shared<SolveOptions>();
  CLI::App* cmd = root.add_subcommand("cut-solve", "One cut update on a JSON tree (errors, residency, start cut, budgets)");
  cmd->add_option("tree", o->tree, "TREE.json: {nodes: [{id, parent, error, voxels, resident}], cut, budget_bricks, budget_uploads, total_voxels}")->required();
  cmd->add_option("--method", o->method, "naive | improved | improved-net | improved-upload | ours | lagrangian | optimal")
      ->capture_default_str()
      ->check(CLI::IsMember({"naive", "improved", "improved-net", "improved-upload", "ours", "lagrangian", "optimal"}));
  cmd->callback([o, &exit_code] { exit_code = runSolve(*o); });
});

}  // namespace
}  // namespace volroam::app
