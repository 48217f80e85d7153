// `volroam bench preint [--json FILE] [--quick]`: Table 5 of the seed and further. For two TFs
// like the paper's (high-frequency with short support; almost linear over the whole range) and
// exponential (k = 7, 9) and uniform layouts: build time of every method, speed-up over naive in
// the same run, max and mean absolute error against the reference (the full table at small n,
// a random sample of entries above), printed like Table 5, written as JSON, and charted.
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <random>
#include <sstream>

#include <nlohmann/json.hpp>

#include "app/bench_util.h"
#include "app/command.h"
#include "app/volume_input.h"
#include "volume/preintegration.h"

namespace volroam::app {
namespace {

using nlohmann::json;

struct BenchOptions {
  std::string json_path, chart;
  bool quick = false;
};

// Twelve narrow peaks on [0.3, 0.8], zero elsewhere (like the IE TF: high frequencies, short support).
TransferFunction highFrequencyTf() {
  std::vector<TfPoint> p{{0.0, glm::dvec4(0.0)}, {0.3, glm::dvec4(0.0)}};
  for (int i = 0; i < 12; ++i) {
    const double c = 0.32 + 0.04 * i, a = 0.25 + 0.3 * ((i * 7) % 5) / 4.0;
    p.push_back({c - 0.006, {0.2, 0.3, 0.8, 0.0}});
    p.push_back({c, {(i % 3) / 2.0, ((i + 1) % 3) / 2.0, ((i + 2) % 3) / 2.0, a}});
    p.push_back({c + 0.006, {0.8, 0.3, 0.2, 0.0}});
  }
  p.push_back({0.8, glm::dvec4(0.0)});
  p.push_back({1.0, glm::dvec4(0.0)});
  return TransferFunction::create(p).value();
}

// A gentle, almost linear ramp over the whole range (like the VF8b TF: simple, wide support).
TransferFunction almostLinearTf() {
  return TransferFunction::create({{0.0, {0.1, 0.2, 0.6, 0.0}},
                                   {0.5, {0.5, 0.4, 0.4, 0.09}},
                                   {1.0, {0.9, 0.7, 0.2, 0.2}}})
      .value();
}

struct MethodRun {
  std::string name;
  PreintMethod method;
  int threads;
};
const std::vector<MethodRun> kRuns = {{"naive", PreintMethod::Naive, 1},
                                      {"reuse", PreintMethod::Reuse, 1},
                                      {"fast-1t", PreintMethod::Fast, 1},
                                      {"fast-2t", PreintMethod::Fast, 2}};

struct Result {
  bool ran = false;
  double seconds = 0.0;
  PreintError error;
};

struct Row {
  std::string tf, layout;
  int k = 0, n = 0, slices = 0;
  std::string ref_kind;  // "full", "sampled N" or "none"
  double ref_seconds = 0.0;
  std::vector<Result> results;  // per kRuns
};

double timeBuild(const TransferFunction& tf, const PreintSpec& spec, PreintMethod m, int threads,
                 int repeats, PreintTable& out) {
  double best = 1e300;
  for (int r = 0; r < repeats; ++r) {
    const auto t0 = std::chrono::steady_clock::now();
    out = buildPreintegration(tf, spec, {m, threads}).value();
    best = std::min(best, std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count());
  }
  return best;
}

// Error at a random sample of entries against the reference integrator (for large n).
struct Sample {
  int slice, f, b;
  glm::dvec4 value;
};
std::vector<Sample> sampleReference(const TransferFunction& tf, const PreintTable& shape, int count) {
  std::mt19937 rng(12345);
  std::uniform_int_distribution<int> slice(0, shape.slices() - 1), node(0, shape.n() - 1);
  std::vector<Sample> s(static_cast<std::size_t>(count));
  for (auto& e : s) {
    e.slice = slice(rng);
    e.f = node(rng);
    e.b = node(rng);
    e.value = preintegrateSegment(tf, shape.node(e.f), shape.node(e.b), shape.h()[static_cast<std::size_t>(e.slice)]);
  }
  return s;
}

PreintError sampledError(const PreintTable& t, const std::vector<Sample>& samples) {
  PreintErrorAccumulator acc;
  for (const auto& s : samples) {
    const glm::vec4 v = t.entry(s.slice, s.f, s.b);
    for (int c = 0; c < 4; ++c) acc.add(static_cast<double>(v[c]), s.value[c]);
  }
  return acc.result();
}

struct Config {
  std::string tf_name;
  const TransferFunction* tf;
  PreintLayout layout;
  int k;
  std::vector<int> ns;
  int naive_max_n;  // naive and reuse up to here ("--" above, as in the paper)
};

Row runConfig(const Config& c, int n, int full_ref_max_n, int samples) {
  Row row{c.tf_name, preintLayoutName(c.layout), c.k, n, 0, "none", 0.0, {}};
  PreintSpec spec;
  spec.n = n;
  spec.layout = c.layout;
  spec.k = c.k;
  PreintTable ref, t;
  std::vector<Sample> sampled;
  const auto t0 = std::chrono::steady_clock::now();
  if (n <= full_ref_max_n) {
    ref = buildPreintegration(*c.tf, spec, {PreintMethod::Reference, 2}).value();
    row.ref_kind = "full";
  } else if (samples > 0) {
    sampled = sampleReference(*c.tf, PreintTable(n, 0.0, 1.0, c.layout, preintSlices(spec)->h), samples);
    row.ref_kind = "sampled " + std::to_string(samples);
  }
  row.ref_seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  for (const auto& run : kRuns) {
    Result r;
    const bool lum = run.method != PreintMethod::Fast;
    if (!(lum && n > c.naive_max_n)) {
      const int repeats = lum ? (n <= 128 ? 3 : 1) : (n <= 512 ? 5 : 2);
      r.seconds = timeBuild(*c.tf, spec, run.method, run.threads, repeats, t);
      r.ran = true;
      row.slices = t.slices();
      if (row.ref_kind == "full") r.error = comparePreintTables(t, ref);
      else if (!sampled.empty()) r.error = sampledError(t, sampled);
    }
    row.results.push_back(r);
  }
  return row;
}

std::string seconds(const Result& r) {
  if (!r.ran) return "--";
  char buf[32];
  std::snprintf(buf, sizeof buf, "%.4f", r.seconds);
  return buf;
}

std::string errorText(const Result& r, const Row& row) {
  if (!r.ran || row.ref_kind == "none") return "--";
  char buf[48];
  if (r.error.non_finite) std::snprintf(buf, sizeof buf, "NaN/inf(%zu)", r.error.non_finite);
  else std::snprintf(buf, sizeof buf, "%.1e/%.1e", r.error.max_abs, r.error.mean_abs);
  return buf;
}

void printBlock(const std::vector<Row>& rows, const std::string& tf, const std::string& layout, int k) {
  const bool uni = layout == "uniform";
  if (layout == "2d") std::printf("\nTF %s, one 2d table (h = 1), seconds\n", tf.c_str());
  else std::printf("\nTF %s, %s table, k = %d (%s entries), seconds\n", tf.c_str(), layout.c_str(), k,
                   uni ? "2k n^2" : "k n^2");
  std::printf("%6s %10s %10s %7s %10s %10s %9s | max/mean abs error vs reference: %-12s %-17s %-17s %-17s %s\n",
              "n", "Naive", "Reuse", "%Impr", "Fast 1t", "Fast 2t", "x naive", "naive", "reuse",
              "fast-1t", "fast-2t", "(reference)");
  for (const Row& r : rows) {
    if (r.tf != tf || r.layout != layout || r.k != k) continue;
    const Result &nv = r.results[0], &ru = r.results[1], &f1 = r.results[2], &f2 = r.results[3];
    char impr[16] = "--", speed[16] = "--";
    if (nv.ran && ru.ran) std::snprintf(impr, sizeof impr, "%.1f", 100.0 * (1.0 - ru.seconds / nv.seconds));
    if (nv.ran && f1.ran) std::snprintf(speed, sizeof speed, "%.0f", nv.seconds / std::min(f1.seconds, f2.seconds));
    std::printf("%6d %10s %10s %7s %10s %10s %9s | %-17s %-17s %-17s %-17s %s\n", r.n, seconds(nv).c_str(),
                seconds(ru).c_str(), impr, seconds(f1).c_str(), seconds(f2).c_str(), speed,
                errorText(nv, r).c_str(), errorText(ru, r).c_str(), errorText(f1, r).c_str(),
                errorText(f2, r).c_str(), r.ref_kind.c_str());
  }
}

json toJson(const std::vector<Row>& rows, const BenchOptions& o) {
  json j;
  j["machine"] = machineDescription();
  j["command"] = commandLine();
  j["quick"] = o.quick;
  j["rows"] = json::array();
  for (const Row& r : rows) {
    json row{{"tf", r.tf}, {"layout", r.layout}, {"k", r.k}, {"n", r.n}, {"slices", r.slices},
             {"reference", r.ref_kind}, {"reference_seconds", r.ref_seconds}, {"methods", json::object()}};
    for (std::size_t i = 0; i < kRuns.size(); ++i) {
      const Result& res = r.results[i];
      if (!res.ran) continue;
      json m{{"seconds", res.seconds}};
      if (r.results[0].ran) m["speedup_over_naive"] = r.results[0].seconds / res.seconds;
      if (r.ref_kind != "none") {
        m["max_abs_error"] = res.error.max_abs;
        m["mean_abs_error"] = res.error.mean_abs;
        m["non_finite"] = res.error.non_finite;
      }
      row["methods"][kRuns[i].name] = m;
    }
    j["rows"].push_back(row);
  }
  return j;
}

// Build time against max error, one point per (row, method); failures (NaN, error >= 1) at 1.
void chart(const std::vector<Row>& rows, const std::string& png) {
  std::ostringstream s;
  s << "set terminal png size 760,480 font ',10'\nset output '" << png << "'\n"
    << "set logscale xy\nset format y '10^{%L}'\nset xlabel 'build time (s)'\n"
    << "set ylabel 'max abs error vs reference (failures at 1)'\nset key bottom right\nset grid\n"
    << "set title 'Pre-integration: build time vs accuracy (both TFs, all layouts and n)'\n";
  for (std::size_t i = 0; i < kRuns.size(); ++i) {
    s << "$m" << i << " << EOD\n";
    for (const Row& r : rows) {
      const Result& res = r.results[i];
      if (!res.ran || r.ref_kind == "none") continue;
      const double err = res.error.non_finite ? 1.0 : std::clamp(res.error.max_abs, 1e-9, 1.0);
      s << res.seconds << " " << err << "\n";
    }
    s << "EOD\n";
  }
  s << "plot ";
  for (std::size_t i = 0; i < kRuns.size(); ++i)
    s << (i ? ", " : "") << "$m" << i << " with points pt " << (i + 5) << " ps 1.2 title '" << kRuns[i].name << "'";
  s << "\n";
  if (runGnuplot(s.str())) std::printf("\nchart: %s\n", png.c_str());
}

int runBench(const BenchOptions& o) {
  const TransferFunction hf = highFrequencyTf(), lin = almostLinearTf();
  std::vector<Config> configs;
  int full_ref_max_n = 64, samples = 400;
  if (o.quick) {
    configs = {{"high-frequency", &hf, PreintLayout::Exponential, 7, {32, 64}, 64},
               {"almost-linear", &lin, PreintLayout::Exponential, 9, {32, 64}, 64},
               {"almost-linear", &lin, PreintLayout::Uniform, 3, {32}, 64},
               {"almost-linear", &lin, PreintLayout::TwoD, 1, {256}, 256}};
    full_ref_max_n = 32;
    samples = 100;
  } else {
    const std::vector<int> big = {64, 128, 256, 512, 1024, 2048}, mid = {64, 128, 256, 512};
    for (auto [name, tf] : {std::pair{"high-frequency", &hf}, std::pair{"almost-linear", &lin}}) {
      configs.push_back({name, tf, PreintLayout::Exponential, 7, big, 2048});
      configs.push_back({name, tf, PreintLayout::Exponential, 9, big, 1024});
      configs.push_back({name, tf, PreintLayout::Uniform, 7, mid, 512});
      // The paper's TF-editing case: one 256 x 256 table at constant step.
      configs.push_back({name, tf, PreintLayout::TwoD, 1, {256}, 256});
    }
  }
  std::printf("bench preint: machine %s\ncommand: %s\n", machineDescription().c_str(), commandLine().c_str());
  std::printf("naive/reuse/fast-1t single-threaded, fast-2t two threads; times are the best of 1-5 runs;\n"
              "errors: full reference table for n <= %d, else %d random entries by the reference integrator\n",
              full_ref_max_n, samples);
  std::vector<Row> rows;
  for (const Config& c : configs) {
    for (int n : c.ns) {
      rows.push_back(runConfig(c, n, full_ref_max_n, samples));
      if (stderrIsTerminal()) std::fprintf(stderr, "  done %s %s k=%d n=%d\n", c.tf_name.c_str(), preintLayoutName(c.layout), c.k, n);
    }
  }
  for (const Config& c : configs) {
    bool first = true;
    for (const Config& d : configs)
      if (&d < &c && d.tf_name == c.tf_name && d.layout == c.layout && d.k == c.k) first = false;
    if (first) printBlock(rows, c.tf_name, preintLayoutName(c.layout), c.k);
  }
  if (!o.json_path.empty()) {
    auto w = writeJsonAtomically(o.json_path, toJson(rows, o));
    if (!w) return fail(w.error().message);
    std::printf("\njson: %s\n", o.json_path.c_str());
  }
  const std::string png = o.chart.empty()
                              ? (std::filesystem::path(scenesDir()).parent_path() / "docs/charts/preint.png").string()
                              : o.chart;
  chart(rows, png);
  return 0;
}

const BenchRegistrar reg("preint", [](CLI::App& bench, int& exit_code) {
  auto o = std::make_shared<BenchOptions>();
  CLI::App* cmd = bench.add_subcommand("preint", "Pre-integration: Table 5 (naive vs reuse vs fast), errors, chart");
  cmd->add_option("--json", o->json_path, "Write the results as JSON");
  cmd->add_flag("--quick", o->quick, "Small tables only (seconds)");
  cmd->add_option("--chart", o->chart, "PNG chart path (default docs/charts/preint.png in the source tree)");
  cmd->callback([o, &exit_code] { exit_code = runBench(*o); });
});

}  // namespace
}  // namespace volroam::app
