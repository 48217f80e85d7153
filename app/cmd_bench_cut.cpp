// `volroam bench cut [--json FILE] [--quick]`: Table 3 of the seed (input, output and reduced
// error, % of the optimal reduction) for a moving PI and for TF editing on the angio and head
// phantoms (real D(b) from brick stores), per-frame update time against N, M and the dataset
// size (virtual volumes with SYNTHETIC D, labelled so), the stability rows, the optimal cut's
// cost, and a gnuplot chart of error reduction against update time.
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <random>
#include <thread>

#include <nlohmann/json.hpp>

#include "app/bench_util.h"
#include "app/command.h"
#include "app/volume_input.h"
#include "volume/brick_builder.h"
#include "volume/brick_store.h"
#include "volume/cut_update.h"
#include "volume/optimal_cut.h"

namespace volroam::app {
namespace {

using Clock = std::chrono::steady_clock;
using nlohmann::json;
constexpr CutPriority kGreedy[] = {CutPriority::Naive, CutPriority::Improved, CutPriority::ImprovedNet,
                                   CutPriority::Ours, CutPriority::Lagrangian};

// The greedy methods measured: the three priorities with section 4's literal stopping rules, and
// the same with `skip_unaffordable` (a split that does not fit this frame is set aside, not the end).
struct Variant {
  CutPriority priority;
  bool skip;
  std::string name() const { return std::string(priorityName(priority)) + (skip ? "+skip" : ""); }
};
// (ours and lagrangian always go on past refused splits: they have no literal variant.)
const std::vector<Variant> kVariants = {
    {CutPriority::Naive, false}, {CutPriority::Improved, false}, {CutPriority::ImprovedNet, false},
    {CutPriority::Naive, true},  {CutPriority::Improved, true},  {CutPriority::ImprovedNet, true},
    {CutPriority::ImprovedUpload, false}, {CutPriority::ImprovedUpload, true}, {CutPriority::Ours, false},
    {CutPriority::Lagrangian, false}};
const std::size_t kOpt = kVariants.size();  // index of the optimal row

double msSince(Clock::time_point t0) {
  return std::chrono::duration<double, std::milli>(Clock::now() - t0).count();
}

struct BenchOptions {
  std::string json_path;
  std::string chart;
  std::string cache = "out/bench-cut";
  bool quick = false;
  // What to run (all by default) and, for the timing tables, which methods.
  std::vector<std::string> parts = {"table3", "budgets", "size", "stability", "optimal"};
  std::vector<std::string> methods;  // empty: every variant
  std::vector<std::uint32_t> sizes;  // edges of the size table (empty: 256 ... 2048, quick: 256, 512)
  std::uint32_t size_brick = 16;     // B of the size table's virtual volumes
  bool part(const char* name) const { return std::find(parts.begin(), parts.end(), name) != parts.end(); }
  bool timed(const Variant& v) const {
    return methods.empty() || std::find(methods.begin(), methods.end(), v.name()) != methods.end();
  }
};

// The 1-minute load average (the machine is shared: timings are only comparable within a run).
double loadAverage() {
  std::ifstream in("/proc/loadavg");
  double l = -1.0;
  in >> l;
  return l;
}

std::string cpuModel() {
  std::ifstream in("/proc/cpuinfo");
  std::string line;
  while (std::getline(in, line))
    if (line.rfind("model name", 0) == 0) return line.substr(line.find(':') + 2);
  return "unknown";
}

// Timed: no O(N) invariant check inside the frame (as in release builds); Table 3 checks every
// method's cut against both budgets after each frame, outside the timed call.
CutUpdateOptions optionsFor(CutPriority p, bool stabilised = true, bool skip = false) {
  CutUpdateOptions o;
  o.priority = p;
  o.check_every_frame = false;
  o.skip_unaffordable = skip;
  if (!stabilised) {
    o.hysteresis = 0.0;
    o.exchange_check = false;
  }
  return o;
}

// ---- phantoms with real D -------------------------------------------------------------------

struct Phantom {
  std::string name;
  std::unique_ptr<BrickStore> store;
  TransferFunction tf;
};

Expected<Phantom> openPhantom(const std::string& name, std::uint32_t size, const std::string& cache) {
  const std::string spec = name + ":" + std::to_string(size);
  const std::filesystem::path path =
      std::filesystem::path(cache) / (name + "-" + std::to_string(size) + "-seed1-b16.vrs");
  std::error_code ec;
  std::filesystem::create_directories(cache, ec);
  if (!std::filesystem::exists(path) || !BrickStore::open(path)) {
    VR_TRY(auto source, openVolume(spec));
    BuildOptions build;
    build.brick_size = 16;
    std::fprintf(stderr, "bench cut: preprocessing %s into %s\n", spec.c_str(), path.c_str());
    VR_TRY_STATUS(buildBrickStore(*source, path, build));
  }
  VR_TRY(auto store, BrickStore::open(path));
  VR_TRY(auto tf, TransferFunction::load(scenesDir() + "/tf/" + name + ".json"));
  return Phantom{spec, std::move(store), std::move(tf)};
}

// The TF being edited: the inner control points slide by 6 data units per frame and the opacity
// fades by 1% per frame, like a user dragging the ramp.
TransferFunction editedTf(const TransferFunction& base, int frame) {
  const double shift = 6.0 * frame;
  const double gain = 1.0 - 0.01 * frame;
  std::vector<TfPoint> points = base.points();  // linear colours
  for (std::size_t i = 0; i < points.size(); ++i) {
    if (i > 0 && i + 1 < points.size()) points[i].value += shift;
    points[i].rgba.a = std::min(1.0, points[i].rgba.a * gain);
  }
  auto tf = TransferFunction::create(points, ColourSpace::LinearRec709, base.opacityReferenceVoxels());
  VR_CHECK(tf.ok(), "edited TF is invalid");
  return std::move(tf).value();
}

glm::dvec3 piPath(glm::dvec3 dims, int frame) {
  const double f = frame;
  return dims * (glm::dvec3(0.5) + 0.33 * glm::dvec3(std::sin(0.021 * f), std::sin(0.033 * f + 1.0),
                                                     std::cos(0.017 * f)));
}

struct MethodRow {
  std::string method;
  double input = 0, output = 0, ms = 0;
  std::uint32_t forced = 0;
};

struct Scenario {
  std::string dataset, kind;
  CutBudgets budgets;
  int frames = 0;
  std::vector<MethodRow> rows;  // kVariants, then optimal
};

// Every method starts each frame from the same cut (the improved method's running cut), as in
// the seed's Table 3; the optimal gets the same budgets and the same resident set.
Scenario runTable3(const Phantom& ph, bool tf_editing, const CutBudgets& budgets, int frames, int warmup) {
  const BrickStore& store = *ph.store;
  const glm::dvec3 dims(store.layout().dims());
  CutTree tree = CutTree::fromLayout(store.layout(), store.distortions(ph.tf), store.transparency(ph.tf));
  CutUpdater ref(tree, optionsFor(CutPriority::Improved));
  const Importance start{tf_editing ? dims * 0.5 : piPath(dims, 0), 1.0};
  for (int w = 0; w < warmup; ++w) ref.update(start, budgets);
  Scenario sc{ph.name, tf_editing ? "TF editing" : "moving PI", budgets, frames, {}};
  for (const Variant& v : kVariants) sc.rows.push_back({v.name()});
  sc.rows.push_back({"optimal"});
  for (int f = 1; f <= frames; ++f) {
    const Importance imp{tf_editing ? dims * 0.5 : piPath(dims, f), 1.0};
    std::vector<double> d;
    std::vector<std::uint8_t> t;
    if (tf_editing) {
      const TransferFunction tf = editedTf(ph.tf, f);
      d = store.distortions(tf);
      t = store.transparency(tf);
    }
    const CutTree before = tree;
    const std::vector<std::uint32_t> prev = ref.cut();
    double input = 0.0;
    std::uint32_t forced = 0;
    for (std::size_t m = 0; m < kVariants.size(); ++m) {
      CutTree copy = before;
      CutUpdater up(copy, optionsFor(kVariants[m].priority, true, kVariants[m].skip));
      VR_CHECK(up.setCut(prev).ok(), "bench: the reference cut is not a cut");
      if (tf_editing) copy.setDistortionAndTransparency(d, t);
      const auto t0 = Clock::now();
      if (tf_editing) up.updateAfterTfChange(imp, budgets);
      else up.update(imp, budgets);
      sc.rows[m].ms += msSince(t0);
      VR_CHECK(checkCut(copy, up.cut(), budgets.max_bricks, budgets.max_uploads + up.lastStats().forced_uploads).ok(),
               "bench: a method left an invalid cut or broke a budget");
      sc.rows[m].input += up.lastStats().input_error;
      sc.rows[m].output += up.lastStats().output_error;
      sc.rows[m].forced += up.lastStats().forced_uploads;
      forced = std::max(forced, up.lastStats().forced_uploads);
      input = up.lastStats().input_error;
    }
    // After a TF change covering new regions may force uploads over M; the optimal gets the
    // largest allowance any greedy method was forced to.
    CutTree opt_tree = before;
    if (tf_editing) opt_tree.setDistortionAndTransparency(d, t);
    const CutBudgets opt_budgets{budgets.max_bricks,
                                 std::max(budgets.max_uploads + forced, minimumUploads(opt_tree))};
    const auto t0 = Clock::now();
    auto opt = optimalCut(opt_tree, imp, opt_budgets);
    sc.rows[kOpt].ms += msSince(t0);
    VR_CHECK(opt.ok(), "bench: no optimal cut");
    sc.rows[kOpt].input += input;
    sc.rows[kOpt].output += opt->error;
    sc.rows[kOpt].forced += opt_budgets.max_uploads - budgets.max_uploads;
    if (tf_editing) {
      tree.setDistortionAndTransparency(std::move(d), std::move(t));
      ref.updateAfterTfChange(imp, budgets);
    } else {
      ref.update(imp, budgets);
    }
  }
  for (MethodRow& r : sc.rows) {
    r.input /= frames;
    r.output /= frames;
    r.ms /= frames;
  }
  return sc;
}

double percentOfOptimal(const Scenario& sc, std::size_t m) {
  const double opt = sc.rows[kOpt].input - sc.rows[kOpt].output;
  const double got = sc.rows[m].input - sc.rows[m].output;
  return opt > 0 ? 100.0 * got / opt : 100.0;
}

void printTable3(const std::vector<Scenario>& scenarios) {
  const char* letters = "abcdefghijklmnop";
  std::printf("\nTable 3: error E(cut) averaged over the frames (x1e3; input = previous cut under the new PI/TF)\n");
  for (const char* kind : {"moving PI", "TF editing"}) {
    std::printf("\n%-12s %-22s %10s %10s %10s %9s %9s\n", kind, "method", "input", "output", "reduced",
                "%reduc.", "ms/frame");
    for (const Scenario& sc : scenarios) {
      if (sc.kind != kind) continue;
      for (std::size_t m = 0; m < sc.rows.size(); ++m) {
        const MethodRow& r = sc.rows[m];
        std::printf("%-12s (%c) %-18s %10.4f %10.4f %10.4f %8.1f%% %9.3f%s\n", m == 0 ? sc.dataset.c_str() : "",
                    letters[m], r.method.c_str(), 1e3 * r.input, 1e3 * r.output, 1e3 * (r.input - r.output),
                    percentOfOptimal(sc, m), r.ms, r.forced ? "  (TF forced uploads over M)" : "");
      }
      std::printf("%-12s N=%u M=%u, %d frames\n", "", sc.budgets.max_bricks, sc.budgets.max_uploads, sc.frames);
    }
  }
}

json scenarioJson(const Scenario& sc) {
  json rows = json::array();
  for (std::size_t m = 0; m < sc.rows.size(); ++m) {
    const MethodRow& r = sc.rows[m];
    rows.push_back({{"method", r.method}, {"input_error", r.input}, {"output_error", r.output},
                    {"reduced_error", r.input - r.output}, {"percent_of_optimal", percentOfOptimal(sc, m)},
                    {"ms_per_frame", r.ms}, {"forced_uploads", r.forced}});
  }
  return {{"dataset", sc.dataset}, {"scenario", sc.kind}, {"N", sc.budgets.max_bricks},
          {"M", sc.budgets.max_uploads}, {"frames", sc.frames}, {"rows", rows}};
}

// ---- timing on virtual volumes (synthetic D) ------------------------------------------------

struct Timing {
  double mean = 0, median = 0, p95 = 0;
};

Timing summarise(std::vector<double> v) {
  Timing t;
  if (v.empty()) return t;
  std::sort(v.begin(), v.end());
  for (double x : v) t.mean += x;
  t.mean /= static_cast<double>(v.size());
  t.median = v[v.size() / 2];
  t.p95 = v[std::min(v.size() - 1, v.size() * 95 / 100)];
  return t;
}

// One timed method on its own copy of a tree: the cut filled to N with a generous upload
// budget, settled for 10 frames at M, then timed frame by frame along the moving PI's path.
struct TimedRun {
  std::unique_ptr<CutTree> tree;
  std::unique_ptr<CutUpdater> up;
  CutBudgets budgets;
  glm::dvec3 dims{0.0};
  int frame = 11;
  std::vector<double> ms;
  // Work per timed frame, summed (CutFrameStats): what the time is spent on.
  double refinements = 0, candidates = 0, splittable = 0, queued = 0, pulled = 0, splits = 0, collapses = 0;

  TimedRun(const CutTree& base, const Variant& v, const CutBudgets& b)
      : tree(std::make_unique<CutTree>(base)), budgets(b), dims(glm::dvec3(base.boxHi(0))) {
    up = std::make_unique<CutUpdater>(*tree, optionsFor(v.priority, true, v.skip));
    up->update({piPath(dims, 0), 1.0}, {b.max_bricks, b.max_bricks});
    for (int f = 1; f <= 10; ++f) up->update({piPath(dims, f), 1.0}, b);
  }
  void run(int frames) {
    for (int i = 0; i < frames; ++i, ++frame) {
      const Importance imp{piPath(dims, frame), 1.0};
      const auto t0 = Clock::now();
      up->update(imp, budgets);
      ms.push_back(msSince(t0));
      const CutFrameStats& st = up->lastStats();
      refinements += st.refinements;
      candidates += st.candidates;
      splittable += st.splittable;
      queued += st.queued;
      pulled += st.pulled;
      splits += st.splits;
      collapses += st.collapses;
    }
  }
  double perFrame(double sum) const { return ms.empty() ? 0.0 : sum / static_cast<double>(ms.size()); }
};

Timing timeUpdates(const CutTree& base, const Variant& v, const CutBudgets& budgets, int frames) {
  TimedRun run(base, v, budgets);
  run.run(frames);
  return summarise(run.ms);
}

CutTree virtualTree(std::uint32_t edge, std::uint32_t brick, std::uint64_t seed) {
  auto layout = OctreeLayout::create(glm::u32vec3(edge), brick);
  VR_CHECK(layout.ok(), "bench: virtual layout");
  SyntheticField f = syntheticField(*layout, seed);
  return CutTree::fromLayout(*layout, std::move(f.distortion), std::move(f.transparent));
}

// ---- stability ------------------------------------------------------------------------------

struct StabilityRow {
  std::string method, variant;
  int converged_at = -1;           // first frame without change (-1: never within the cap)
  double late_churn = 0;           // nodes entering + leaving per frame over the last frames
  int capped_frames = 0;           // frames stopped by the operation cap (oscillation within a frame)
  double jitter_churn = 0;         // per frame, PI jittering by +-2 voxels after convergence
  double jitter_error = 0;
};

StabilityRow stability(const CutTree& base, CutPriority p, bool stabilised, const CutBudgets& budgets,
                       int cap, int tail, int jitter_frames) {
  CutTree tree = base;
  CutUpdater up(tree, optionsFor(p, stabilised));
  const glm::dvec3 pi = glm::dvec3(tree.boxHi(0)) * glm::dvec3(0.4, 0.55, 0.5);
  StabilityRow row{std::string(priorityName(p)), stabilised ? "stabilised" : "literal (h=0, no exchange check)"};
  for (int f = 1; f <= cap; ++f) {
    const CutDelta d = up.update({pi, 1.0}, budgets);
    if (up.lastStats().stop == StopRule::OperationCap) ++row.capped_frames;
    if (d.entered.empty() && d.left.empty() && row.converged_at < 0) row.converged_at = f;
  }
  std::size_t churn = 0;
  for (int f = 0; f < tail; ++f) {
    const CutDelta d = up.update({pi, 1.0}, budgets);
    churn += d.entered.size() + d.left.size();
    if (up.lastStats().stop == StopRule::OperationCap) ++row.capped_frames;
  }
  row.late_churn = static_cast<double>(churn) / tail;
  std::mt19937_64 rng(5);
  std::uniform_real_distribution<double> jitter(-2.0, 2.0);
  churn = 0;
  for (int f = 0; f < jitter_frames; ++f) {
    const CutDelta d = up.update({pi + glm::dvec3(jitter(rng), jitter(rng), jitter(rng)), 1.0}, budgets);
    churn += d.entered.size() + d.left.size();
    row.jitter_error += up.lastStats().output_error;
  }
  row.jitter_churn = static_cast<double>(churn) / jitter_frames;
  row.jitter_error /= jitter_frames;
  return row;
}

struct EdgeRow {
  std::string method, edge, outcome;
  bool valid = false;
};

std::vector<EdgeRow> edgeCases(const CutTree& base, const CutBudgets& budgets) {
  std::vector<EdgeRow> rows;
  const glm::dvec3 dims = glm::dvec3(base.boxHi(0));
  for (CutPriority p : kGreedy) {
    const std::string name(priorityName(p));
    auto run = [&](const char* edge, auto&& body) {
      CutTree tree = base;
      CutUpdater up(tree, optionsFor(p));
      for (int f = 0; f < 40; ++f) up.update({piPath(dims, f), 1.0}, budgets);
      EdgeRow r{name, edge, body(tree, up), false};
      r.valid = checkCut(tree, up.cut(), std::uint64_t(-1), 0).ok();
      rows.push_back(r);
    };
    run("M = 0", [&](CutTree&, CutUpdater& up) {
      std::size_t uploads = 0, changes = 0;
      for (int f = 40; f < 60; ++f) {
        const CutDelta d = up.update({piPath(dims, 3 * f), 1.0}, {budgets.max_bricks, 0});
        uploads += d.uploads.size();
        changes += d.entered.size() + d.left.size();
      }
      return std::to_string(uploads) + " uploads, " + std::to_string(changes) + " changes in 20 frames";
    });
    run("N = 1", [&](CutTree&, CutUpdater& up) {
      for (int f = 0; f < 5; ++f) up.update({piPath(dims, f), 1.0}, {1, budgets.max_uploads});
      return "cut of " + std::to_string(up.cut().size()) + " brick(s), stop " +
             std::string(stopRuleName(up.lastStats().stop));
    });
    run("budgets > tree", [&](CutTree& tree, CutUpdater& up) {
      const CutBudgets huge{tree.size(), tree.size()};
      up.update({piPath(dims, 0), 1.0}, huge);
      const std::size_t again = [&] {
        const CutDelta d = up.update({piPath(dims, 0), 1.0}, huge);
        return d.entered.size() + d.left.size();
      }();
      char buf[160];
      std::snprintf(buf, sizeof buf, "cut = %zu of %llu visible leaves, error %.3g, then %zu changes",
                    up.cut().size(), static_cast<unsigned long long>(tree.visibleLeaves(0)),
                    up.lastStats().output_error, again);
      return std::string(buf);
    });
    run("all transparent, then opaque", [&](CutTree& tree, CutUpdater& up) {
      const std::vector<double> d = tree.distortions();
      const std::vector<std::uint8_t> was(tree.size(), 0);
      tree.setDistortionAndTransparency(d, std::vector<std::uint8_t>(tree.size(), 1));
      const CutDelta gone = up.updateAfterTfChange({piPath(dims, 0), 1.0}, budgets);
      const std::size_t empty = up.cut().size();
      tree.setDistortionAndTransparency(d, was);
      const CutDelta back = up.updateAfterTfChange({piPath(dims, 0), 1.0}, budgets);
      return std::to_string(gone.left.size()) + " left, cut " + std::to_string(empty) + "; re-covered: " +
             std::to_string(up.cut().size()) + " bricks, " + std::to_string(back.uploads.size()) + " uploads";
    });
    run("PI far outside", [&](CutTree&, CutUpdater& up) {
      const Importance far{glm::dvec3(1e7, -1e7, 5e6), 1.0};
      int frames = 0;
      for (; frames < 300; ++frames) {
        const CutDelta d = up.update(far, budgets);
        if (d.entered.empty() && d.left.empty()) break;
      }
      char buf[120];
      std::snprintf(buf, sizeof buf, "converged after %d frames, %zu bricks, error %.3g", frames,
                    up.cut().size(), up.lastStats().output_error);
      return std::string(buf);
    });
  }
  return rows;
}

// ---- the chart ------------------------------------------------------------------------------

void writeChart(const std::vector<Scenario>& scenarios, const std::string& png) {
  const auto dir = std::filesystem::temp_directory_path();
  const auto data = dir / ("volroam-bench-cut-" + std::to_string(::getpid()) + ".dat");
  {
    std::ofstream out(data);
    for (std::size_t m = 0; m <= kOpt; ++m) {
      out << "# " << (m < kOpt ? kVariants[m].name() : std::string("optimal")) << "\n";
      for (const Scenario& sc : scenarios)
        out << sc.rows[m].ms << " " << percentOfOptimal(sc, m) << " \"" << sc.dataset << " "
            << (sc.kind == "moving PI" ? "PI" : "TF") << "\"\n";
      out << "\n\n";
    }
  }
  std::error_code ec;
  std::filesystem::create_directories(std::filesystem::path(png).parent_path(), ec);
  const auto script = dir / ("volroam-bench-cut-" + std::to_string(::getpid()) + ".gp");
  {
    std::ofstream gp(script);
    gp << "set terminal png size 900,540\nset output '" << png << "'\n"
       << "set title 'Cut update: error reduction vs update time (per frame, Table 3 scenarios)'\n"
       << "set xlabel 'update time per frame [ms] (log)'\nset ylabel 'reduction, % of optimal'\n"
       << "set logscale x\nset grid\nset key bottom right\nset yrange [0:105]\n"
       << "plot ";
    const int point_types[] = {6, 4, 8, 7, 5, 9, 3, 11, 15, 1, 13};
    for (std::size_t m = 0; m <= kOpt; ++m)
      gp << (m == 0 ? "'" + data.string() + "'" : std::string("''")) << " index " << m
         << " using 1:2 with points pt " << point_types[std::min<std::size_t>(m, 10)] << " ps 1.5 title '"
         << (m < kOpt ? kVariants[m].name() : std::string("optimal (DP)")) << "', ";
    gp << "'' index " << kOpt - 1 << " using 1:2:3 with labels offset 0,1 font ',8' notitle\n";
  }
  const std::string cmd = "gnuplot " + script.string() + " 2>&1";
  if (std::system(cmd.c_str()) != 0) std::fprintf(stderr, "bench cut: gnuplot failed; no chart\n");
  else std::printf("\nchart: %s\n", png.c_str());
  std::filesystem::remove(data, ec);
  std::filesystem::remove(script, ec);
}

// ---- the run --------------------------------------------------------------------------------

void table3Part(const BenchOptions& o, const std::vector<Phantom>& phantoms, json& out,
                std::vector<Scenario>& scenarios) {
  const CutBudgets t3 = o.quick ? CutBudgets{128, 8} : CutBudgets{1024, 32};
  const int pi_frames = o.quick ? 4 : 50, tf_frames = o.quick ? 3 : 25, warm = o.quick ? 30 : 60;
  for (const Phantom& ph : phantoms) {
    scenarios.push_back(runTable3(ph, false, t3, pi_frames, warm));
    scenarios.push_back(runTable3(ph, true, t3, tf_frames, warm));
  }
  printTable3(scenarios);
  out["table3"] = json::array();
  for (const Scenario& sc : scenarios) out["table3"].push_back(scenarioJson(sc));
  for (std::size_t m = 0; m < kVariants.size(); ++m) {
    double sum = 0, lowest = 100.0;
    for (const Scenario& sc : scenarios) {
      sum += percentOfOptimal(sc, m);
      lowest = std::min(lowest, percentOfOptimal(sc, m));
    }
    const double avg = sum / static_cast<double>(scenarios.size());
    std::printf("average %% of optimal reduction, %-18s %.1f%% (lowest scenario %.1f%%)\n",
                kVariants[m].name().c_str(), avg, lowest);
    out["average_percent_of_optimal"][kVariants[m].name()] = avg;
  }
}

// Update time against N and M on a virtual 2048^3 (B = 32) with synthetic D.
void budgetsPart(const BenchOptions& o, json& out) {
  const std::uint32_t vedge = o.quick ? 512 : 2048;
  const int timed = o.quick ? 20 : 150;
  std::printf("\nUpdate time per frame [ms], virtual %u^3 volume, B=32, SYNTHETIC D (timing only), moving PI\n", vedge);
  const CutTree vtree = virtualTree(vedge, 32, 11);
  std::printf("  %u nodes\n  %-18s %6s %5s %9s %9s %9s\n", vtree.size(), "method", "N", "M", "median", "mean", "p95");
  std::vector<CutBudgets> grid;
  const std::vector<std::uint32_t> ns = o.quick ? std::vector<std::uint32_t>{256, 1024, 4096}
                                                : std::vector<std::uint32_t>{256, 1024, 4096, 16384};
  for (std::uint32_t n : ns) grid.push_back({n, 64});
  for (std::uint32_t m : {8u, 32u, 128u, 256u}) grid.push_back({4096, m});
  out["time_vs_budgets"] = json::array();
  for (const Variant& v : kVariants) {
    if (!o.timed(v)) continue;
    for (const CutBudgets& b : grid) {
      const Timing t = timeUpdates(vtree, v, b, timed);
      std::printf("  %-18s %6u %5u %9.4f %9.4f %9.4f\n", v.name().c_str(), b.max_bricks,
                  b.max_uploads, t.median, t.mean, t.p95);
      out["time_vs_budgets"].push_back({{"method", v.name()}, {"N", b.max_bricks}, {"M", b.max_uploads},
                                        {"median_ms", t.median}, {"mean_ms", t.mean}, {"p95_ms", t.p95},
                                        {"volume", std::to_string(vedge) + "^3 virtual, synthetic D"}});
    }
  }
}

// Against the dataset size at N = 4096, M = 64 (virtual volumes, B = 16 or --size-brick, synthetic D), with the
// work per frame beside the time: S's queue size at the O(N) refresh (splittable cut nodes), split
// keys made exact, plan candidates, splits, collapses.
void sizePart(const BenchOptions& o, json& out) {
  const int timed = o.quick ? 20 : 150;
  std::printf("\nUpdate time vs dataset size, N=4096 M=64, virtual volumes B=%u, SYNTHETIC D, sizes interleaved\n",
              o.size_brick);
  std::printf("  %-18s %6s %9s %9s %9s %9s %8s %8s %8s %8s %8s %8s %8s\n", "method", "edge", "nodes", "median", "mean",
              "p95", "splittbl", "queued/f", "pulled/f", "refine/f", "cand/f", "split/f", "coll/f");
  out["time_vs_size"] = json::array();
  const std::vector<std::uint32_t> edges = !o.sizes.empty() ? o.sizes
                                           : o.quick          ? std::vector<std::uint32_t>{256, 512}
                                                              : std::vector<std::uint32_t>{256, 512, 1024, 2048};
  // The sizes interleaved: per method, one run per size, advanced in rounds of frames over every
  // size in turn, so a change of the machine's load hits all sizes alike; medians over all rounds.
  std::vector<CutTree> size_trees;
  for (std::uint32_t edge : edges) size_trees.push_back(virtualTree(edge, o.size_brick, 13));
  out["size_brick"] = o.size_brick;
  const int rounds = o.quick ? 2 : 10;
  for (const Variant& v : kVariants) {
    if (!o.timed(v)) continue;
    std::vector<std::unique_ptr<TimedRun>> runs;
    for (const CutTree& t : size_trees) runs.push_back(std::make_unique<TimedRun>(t, v, CutBudgets{4096, 64}));
    for (int r = 0; r < rounds; ++r)
      for (auto& run : runs) run->run(timed / rounds);
    std::vector<double> medians;
    for (std::size_t e = 0; e < edges.size(); ++e) {
      const TimedRun& run = *runs[e];
      const Timing tm = summarise(run.ms);
      medians.push_back(tm.median);
      std::printf("  %-18s %6u %9u %9.4f %9.4f %9.4f %8.0f %8.1f %8.1f %8.1f %8.1f %8.1f %8.1f\n", v.name().c_str(),
                  edges[e], size_trees[e].size(), tm.median, tm.mean, tm.p95, run.perFrame(run.splittable),
                  run.perFrame(run.queued), run.perFrame(run.pulled), run.perFrame(run.refinements),
                  run.perFrame(run.candidates), run.perFrame(run.splits), run.perFrame(run.collapses));
      out["time_vs_size"].push_back({{"method", v.name()}, {"edge", edges[e]}, {"brick", o.size_brick},
                                     {"nodes", size_trees[e].size()},
                                     {"median_ms", tm.median}, {"mean_ms", tm.mean}, {"p95_ms", tm.p95},
                                     {"splittable_per_frame", run.perFrame(run.splittable)},
                                     {"queued_per_frame", run.perFrame(run.queued)},
                                     {"pulled_per_frame", run.perFrame(run.pulled)},
                                     {"refinements_per_frame", run.perFrame(run.refinements)},
                                     {"candidates_per_frame", run.perFrame(run.candidates)},
                                     {"splits_per_frame", run.perFrame(run.splits)},
                                     {"collapses_per_frame", run.perFrame(run.collapses)}});
    }
    const auto [lo, hi] = std::minmax_element(medians.begin(), medians.end());
    std::printf("  %-18s largest/smallest median: %.2fx\n", v.name().c_str(), *hi / *lo);
    out["size_flatness"][v.name()] = *hi / *lo;
  }
}

// Stability and edge cases on the angio phantom (real D).
void stabilityPart(const BenchOptions& o, const CutTree& atree, const std::string& name, json& out) {
  const CutBudgets sb = o.quick ? CutBudgets{128, 8} : CutBudgets{1024, 32};
  std::printf("\nStability, %s, N=%u M=%u: static PI (cap %d frames, then %d more), then PI jittering +-2 voxels\n",
              name.c_str(), sb.max_bricks, sb.max_uploads, o.quick ? 80 : 200, 30);
  std::printf("  %-13s %-34s %10s %11s %12s %13s\n", "method", "variant", "converged", "late churn", "capped frames",
              "jitter churn");
  out["stability"] = json::array();
  for (CutPriority p : kGreedy)
    for (bool stab : {true, false}) {
      const StabilityRow r = stability(atree, p, stab, sb, o.quick ? 80 : 200, 30, o.quick ? 30 : 100);
      std::printf("  %-13s %-34s %10s %11.2f %12d %13.2f\n", r.method.c_str(), r.variant.c_str(),
                  r.converged_at < 0 ? "never" : ("frame " + std::to_string(r.converged_at)).c_str(), r.late_churn,
                  r.capped_frames, r.jitter_churn);
      out["stability"].push_back({{"method", r.method}, {"variant", r.variant}, {"converged_at", r.converged_at},
                                  {"late_churn", r.late_churn}, {"capped_frames", r.capped_frames},
                                  {"jitter_churn", r.jitter_churn}, {"jitter_error", r.jitter_error}});
    }
  std::printf("\nEdge cases, %s, N=%u M=%u\n", name.c_str(), sb.max_bricks, sb.max_uploads);
  out["edge_cases"] = json::array();
  for (const EdgeRow& r : edgeCases(atree, sb)) {
    std::printf("  %-13s %-30s %-5s %s\n", r.method.c_str(), r.edge.c_str(), r.valid ? "valid" : "BROKEN",
                r.outcome.c_str());
    out["edge_cases"].push_back({{"method", r.method}, {"case", r.edge}, {"valid", r.valid}, {"outcome", r.outcome}});
  }
}

// The optimal cut's cost against N and M (angio, after a warm-up at that N).
void optimalPart(const BenchOptions& o, const CutTree& atree, const std::string& name, json& out) {
  std::printf("\nOptimal cut (DP) time per solve, %s (%u nodes)\n  %6s %5s %10s %14s %14s\n", name.c_str(),
              atree.size(), "N", "M", "seconds", "table entries", "merge steps");
  out["optimal_cost"] = json::array();
  const std::vector<std::uint32_t> opt_ns = o.quick ? std::vector<std::uint32_t>{64, 128}
                                                    : std::vector<std::uint32_t>{256, 1024, 2048, 4096};
  const std::vector<std::uint32_t> opt_ms = o.quick ? std::vector<std::uint32_t>{8, 16}
                                                    : std::vector<std::uint32_t>{8, 32, 64};
  bool too_slow = false;
  for (std::uint32_t n : opt_ns)
    for (std::uint32_t m : opt_ms) {
      if (too_slow) continue;
      CutTree tree = atree;
      CutUpdater up(tree, optionsFor(CutPriority::Improved));
      for (int f = 0; f < 10; ++f) up.update({piPath(glm::dvec3(tree.boxHi(0)), 0), 1.0}, {n, n});
      up.update({piPath(glm::dvec3(tree.boxHi(0)), 5), 1.0}, {n, m});
      const auto t0 = Clock::now();
      auto opt = optimalCut(tree, {piPath(glm::dvec3(tree.boxHi(0)), 10), 1.0}, {n, m});
      const double s = msSince(t0) / 1e3;
      VR_CHECK(opt.ok(), "bench: optimal");
      std::printf("  %6u %5u %10.3f %14llu %14llu   (cut %u bricks)\n", n, m, s,
                  static_cast<unsigned long long>(opt->table_entries),
                  static_cast<unsigned long long>(opt->merge_operations), opt->bricks);
      out["optimal_cost"].push_back({{"N", n}, {"M", m}, {"seconds", s}, {"table_entries", opt->table_entries},
                                     {"merge_operations", opt->merge_operations}, {"cut_bricks", opt->bricks}});
      if (s > 60.0) too_slow = true;
    }
}

int runBench(const BenchOptions& o) {
  static const std::vector<std::string> kParts = {"table3", "budgets", "size", "stability", "optimal"};
  for (const std::string& p : o.parts)
    if (std::find(kParts.begin(), kParts.end(), p) == kParts.end())
      return fail("bench cut: unknown part \"" + p + "\" (expected table3, budgets, size, stability, optimal)");
  for (const std::string& m : o.methods)
    if (std::none_of(kVariants.begin(), kVariants.end(), [&](const Variant& v) { return v.name() == m; }))
      return fail("bench cut: unknown method \"" + m + "\" in --methods");
  const auto started = Clock::now();
  json out;
  const std::string command = commandLine();
  std::printf("command: %s\nmachine: %s, %u hardware threads (timings single-threaded)\n", command.c_str(),
              cpuModel().c_str(), std::thread::hardware_concurrency());
  out["command"] = command;
  out["machine"] = {{"cpu", cpuModel()}, {"threads", std::thread::hardware_concurrency()}};
  out["load_average_start"] = loadAverage();
  std::printf("load average (1 min) at start: %.2f\n", loadAverage());

  // The phantoms (real D(b) from the brick stores' histograms and the scenes' TFs).
  std::vector<Phantom> phantoms;
  if (o.part("table3") || o.part("stability") || o.part("optimal"))
    for (const char* name : {"angio", "head"}) {
      auto ph = openPhantom(name, o.quick ? 128 : 512, o.cache);
      if (!ph) return fail(ph.error().message);
      phantoms.push_back(std::move(ph).value());
    }
  std::vector<Scenario> scenarios;
  if (o.part("table3")) table3Part(o, phantoms, out, scenarios);
  if (o.part("budgets")) budgetsPart(o, out);
  if (o.part("size")) sizePart(o, out);
  if (!phantoms.empty()) {
    const Phantom& angio = phantoms[0];
    const CutTree atree = CutTree::fromLayout(angio.store->layout(), angio.store->distortions(angio.tf),
                                              angio.store->transparency(angio.tf));
    if (o.part("stability")) stabilityPart(o, atree, angio.name, out);
    if (o.part("optimal")) optimalPart(o, atree, angio.name, out);
  }
  if (!scenarios.empty()) {
    const std::string png = o.chart.empty()
                                ? (std::filesystem::path(scenesDir()).parent_path() / "docs/charts/cut.png").string()
                                : o.chart;
    writeChart(scenarios, png);
  }
  const double total = msSince(started) / 1e3;
  std::printf("total %.1f s, load average (1 min) at the end: %.2f\n", total, loadAverage());
  out["seconds"] = total;
  out["load_average_end"] = loadAverage();
  if (!o.json_path.empty()) {
    const Status w = writeJsonAtomically(o.json_path, out);
    if (!w.ok()) return fail(w.error().message);
  }
  return 0;
}

const BenchRegistrar reg("cut", [](CLI::App& bench, int& exit_code) {
  auto o = std::make_shared<BenchOptions>();
  CLI::App* cmd = bench.add_subcommand("cut", "Cut update: Table 3, update time vs N, M and size, stability, optimal cost");
  cmd->add_option("--json", o->json_path, "Write the results as JSON");
  cmd->add_flag("--quick", o->quick, "Small volumes and few frames (seconds)");
  cmd->add_option("--chart", o->chart, "PNG chart path (default docs/charts/cut.png in the source tree)");
  cmd->add_option("--cache", o->cache, "Folder for the phantoms' brick stores")->capture_default_str();
  cmd->add_option("--parts", o->parts, "What to run: table3, budgets, size, stability, optimal")
      ->delimiter(',')
      ->capture_default_str();
  cmd->add_option("--methods", o->methods,
                  "Methods of the timing tables (budgets, size), e.g. naive,improved,lagrangian (default: all)")
      ->delimiter(',');
  cmd->add_option("--sizes", o->sizes, "Volume edges of the size table (default 256,512,1024,2048)")
      ->delimiter(',')
      ->check(CLI::Range(64u, 4096u));
  cmd->add_option("--size-brick", o->size_brick,
                  "Brick edge B of the size table's virtual volumes (8: every size's tree exceeds N = 4096)")
      ->check(CLI::IsMember({8u, 16u, 32u}))
      ->capture_default_str();
  cmd->callback([o, &exit_code] { exit_code = runBench(*o); });
});

}  // namespace
}  // namespace volroam::app
