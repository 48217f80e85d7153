// `volroam preint --tf TF.json --n 256 --layout 2d|exponential|uniform --k 9 --method NAME
// --out FILE [--range MIN,MAX] [--check]`: builds a pre-integration table, writes it, prints the
// build time and, with --check, the error against the reference builder.
#include <algorithm>
#include <chrono>
#include <cstdio>
#include <sstream>

#include "app/command.h"
#include "volume/preintegration.h"

namespace volroam::app {
namespace {

struct PreintCliOptions {
  std::string tf, layout = "2d", method = "fast", out, range;
  int n = 256, k = 9, threads = 1;
  double h0 = 1.0, h_max = 0.0;
  bool check = false;
};

Expected<std::pair<double, double>> parseRange(const std::string& text) {
  std::istringstream in(text);
  double lo = 0.0, hi = 0.0;
  char comma = 0;
  if (!(in >> lo >> comma >> hi) || comma != ',' || !(in >> std::ws).eof())
    return makeError("--range: expected MIN,MAX, got '" + text + "'");
  if (!(lo < hi)) return makeError("--range: MIN must be below MAX");
  return std::make_pair(lo, hi);
}

double secondsSince(std::chrono::steady_clock::time_point t0) {
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
}

int runPreint(const PreintCliOptions& o) {
  auto tf = TransferFunction::load(o.tf);
  if (!tf) return fail(tf.error().message);
  auto layout = parsePreintLayout(o.layout);
  if (!layout) return fail(layout.error().message);
  auto method = parsePreintMethod(o.method);
  if (!method) return fail(method.error().message);
  PreintSpec spec;
  spec.n = o.n;
  spec.layout = *layout;
  spec.k = o.k;
  spec.h0 = o.h0;
  spec.h_max = o.h_max;
  // Default range: the TF's own control points (the TF is constant outside them).
  spec.s_min = tf->points().front().value;
  spec.s_max = tf->points().back().value;
  if (!o.range.empty()) {
    auto r = parseRange(o.range);
    if (!r) return fail(r.error().message);
    std::tie(spec.s_min, spec.s_max) = *r;
  }
  const auto t0 = std::chrono::steady_clock::now();
  auto table = buildPreintegration(*tf, spec, {*method, o.threads});
  if (!table) return fail(table.error().message);
  const double seconds = secondsSince(t0);
  auto written = writePreintTable(*table, o.out);
  if (!written) return fail(written.error().message);
  std::printf("preint: %s, n = %d, %d slice%s (h = %g .. %g), range [%g, %g]\n",
              preintLayoutName(spec.layout), spec.n, table->slices(), table->slices() == 1 ? "" : "s",
              table->h().front(), table->h().back(), spec.s_min, spec.s_max);
  const bool threaded = *method == PreintMethod::Fast || *method == PreintMethod::Reference;
  const int threads = threaded ? o.threads : 1;
  std::printf("method %s (%d thread%s): built in %.4f s, wrote %s\n", preintMethodName(*method),
              threads, threads == 1 ? "" : "s", seconds, o.out.c_str());
  if (o.check) {
    const auto t1 = std::chrono::steady_clock::now();
    auto ref = buildPreintegration(*tf, spec, {PreintMethod::Reference, std::max(o.threads, 2)});
    if (!ref) return fail(ref.error().message);
    const double ref_seconds = secondsSince(t1);
    const PreintError e = comparePreintTables(*table, *ref);
    std::printf("check against reference (built in %.2f s): max abs error %.3g, mean %.3g",
                ref_seconds, e.max_abs, e.mean_abs);
    if (e.non_finite) std::printf(", %zu non-finite values", e.non_finite);
    std::printf("\n");
  }
  return 0;
}

const CommandRegistrar reg("preint", [](CLI::App& root, int& exit_code) {
  auto o = std::make_shared<PreintCliOptions>();
  CLI::App* cmd = root.add_subcommand("preint", "Build a pre-integration table (2D or 3D) and write it");
  cmd->add_option("--tf", o->tf, "Transfer function JSON")->required();
  cmd->add_option("--n", o->n, "Entries per scalar axis")->capture_default_str();
  cmd->add_option("--layout", o->layout, "2d, exponential or uniform")->capture_default_str();
  cmd->add_option("--k", o->k, "exponential: k slices; uniform: 2k slices")->capture_default_str();
  cmd->add_option("--h0", o->h0, "Step of the 2d table / first step of exponential (voxels)")->capture_default_str();
  cmd->add_option("--h-max", o->h_max, "uniform: longest step (default 2^(k-1) h0)");
  cmd->add_option("--method", o->method, "reference, naive, reuse or fast")->capture_default_str();
  cmd->add_option("--threads", o->threads, "Threads for fast (the --check reference uses at least 2)")->capture_default_str();
  cmd->add_option("--range", o->range, "Scalar range MIN,MAX in data units (default: the TF's points)");
  cmd->add_option("--out", o->out, "Output table file")->required();
  cmd->add_flag("--check", o->check, "Also build the reference and print the max abs error");
  cmd->callback([o, &exit_code] { exit_code = runPreint(*o); });
});

}  // namespace
}  // namespace volroam::app
