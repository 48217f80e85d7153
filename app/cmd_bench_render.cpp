// `volroam bench render`: Table 4 of the seed and further. Per phantom, the cut converged for a
// pose under N; then frames per second (GPU timestamps) and dE against the reference renderer for
// constant / adaptive-opacity / adaptive-LOD sampling, each with and without ERT, post-classified
// and pre-integrated; and, in the same run, the baseline: a plain ray march of one ordinary 3D
// texture of the same volume with the same step, no bricks, with samples per second of both.
// LOD borders: every row also reports dE and the seam measure near the projected LOD borders of
// its cut (image_metric.h); constant sampling is timed with each LOD transition on the converged
// cut and on a side-by-side cut (finest level beside the next coarser one), and uniform cuts of
// those two levels are measured over the side-by-side cut's borders (the figures without a border:
// what a transition can reach on either side).
#include <algorithm>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <limits>
#include <sstream>
#include <tuple>
#include <utility>

#include <sys/resource.h>

#include <glm/gtc/constants.hpp>

#include "app/bench_util.h"
#include "app/command.h"
#include "app/volume_input.h"
#include "renderer/cut_session.h"
#include "renderer/image_metric.h"
#include "renderer/ray_caster.h"
#include "renderer/vk_check.h"
#include "volume/cut_tree.h"
#include "volume/brick_builder.h"

namespace volroam::app {
namespace {

struct BenchRenderOptions {
  std::string json, chart;
  std::string size = "256x256";
  std::vector<std::string> phantoms{"angio", "head"};
  std::vector<std::string> only;  // configuration names to run (empty: all)
  std::uint32_t volume = 128, brick = kDefaultBrickSize, budget = 32, repeats = 5;
  float step = 0.5f;
  // The view: "default" (1 m in front of the volume, tilted) or "roi" (from the top, the densest
  // vessel region zoomed to fill the view: roiPose below); with `frusta` the cut update also
  // leaves nodes outside both eyes' frusta unsplit, as the frame loop does.
  std::string view = "default";
  bool frusta = false;
  std::string dir = std::filesystem::temp_directory_path().string();
};

struct Config {
  std::string name;
  bool plain = false;
  RayCastSettings settings;
  // The cut drawn: the converged one, the side-by-side one, or (measured over the side-by-side
  // cut's borders) a uniform cut of its finer or its coarser level: the floors of its border
  // figures without a border.
  enum class Cut { Converged, SideBySide, SideFinest, SideCoarser } cut = Cut::Converged;
};

struct Measured {
  std::string phantom, name;
  bool plain = false;
  // Best of the timed frames (other processes share the 2 cores: the minimum is the least
  // disturbed), with the median beside it.
  double frame_ms = 0, raycast_ms = 0, median_frame_ms = 0, fps = 0, samples_per_s = 0;
  // CPU time of this process per frame (lavapipe's threads do the GPU work): less disturbed by
  // other processes on the shared cores than the timestamps, which are wall-clock time.
  double cpu_ms = 0;
  std::uint64_t samples = 0;
  // The march loops' passes each subgroup ran, summed over subgroups (what lock-step SIMD lanes
  // pay for, entry passes included), and the fraction of those lane-passes that did work.
  std::uint64_t simd_passes = 0;
  std::uint64_t simd_entry_passes = 0;  // of simd_passes, brick entries (FrameStats)
  double lane_use = 0;
  ImageDifference de;
  BorderDifference border;
};

std::vector<Config> configs(float step) {
  std::vector<Config> out;
  const std::pair<const char*, SamplingMode> modes[] = {
      {"constant", SamplingMode::Constant}, {"adaptive-opacity", SamplingMode::Opacity}, {"adaptive-lod", SamplingMode::Lod}};
  for (Classification c : {Classification::PostClassified, Classification::PreIntegrated})
    for (const auto& [name, mode] : modes)
      for (bool ert : {false, true}) {
        RayCastSettings s{.sampling = mode, .classification = c, .base_step = step, .h_min = step,
                          .h_max = 4.0f * step, .ert_threshold = ert ? 0.99f : kNoEarlyTermination};
        out.push_back({std::string(name) + (ert ? "+ert" : "") +
                           (c == Classification::PreIntegrated ? " preint" : " post"),
                       false, s});
      }
  out.push_back({"plain-texture constant post", true,
                 {.base_step = step, .h_min = step, .h_max = step, .ert_threshold = kNoEarlyTermination}});
  // The post-classified rows without the empty-space skip (one entry pass per empty grid cell):
  // the same images, timed in the same run, so the skip's gain and Table 4 without it compare.
  for (std::size_t i = 0; i < 6; ++i) {
    Config c = out[i];
    c.name += " skip:off";
    c.settings.empty_space_skip = false;
    out.push_back(c);
  }
  // The same without the occupied-box clip (every sample of a brick's segment): the same images,
  // so the clip's gain and Table 4 without it compare within one run.
  for (std::size_t i = 0; i < 6; ++i) {
    Config c = out[i];
    c.name += " clip:off";
    c.settings.occupied_box_clip = false;
    out.push_back(c);
  }
  // LOD transitions, constant sampling: on the converged cut and on the side-by-side cut, with
  // the zone at one brick, a half and a quarter.
  struct Transition {
    LodTransition mode;
    float zone;
  };
  for (bool side : {false, true})
    for (const Transition& t : {Transition{LodTransition::None, 1.0f}, Transition{LodTransition::Narrow, 1.0f},
                                Transition{LodTransition::Zone, 1.0f}, Transition{LodTransition::Zone, 0.5f},
                                Transition{LodTransition::Zone, 0.25f}}) {
      RayCastSettings s{.base_step = step, .h_min = step, .h_max = step, .ert_threshold = kNoEarlyTermination,
                        .lod_transition = t.mode, .transition_zone = t.zone};
      std::string name = std::string(side ? "side-by-side" : "constant post") + " lod:" + lodTransitionName(t.mode);
      if (t.zone < 1.0f) name += "-" + std::string(t.zone == 0.5f ? "0.5" : "0.25");
      out.push_back({name, false, s, side ? Config::Cut::SideBySide : Config::Cut::Converged});
    }
  const RayCastSettings floor{.base_step = step, .h_min = step, .h_max = step, .ert_threshold = kNoEarlyTermination};
  out.push_back({"side-by-side floor:finer", false, floor, Config::Cut::SideFinest});
  out.push_back({"side-by-side floor:coarser", false, floor, Config::Cut::SideCoarser});
  return out;
}

double median(std::vector<double> v) {
  std::sort(v.begin(), v.end());
  return v.empty() ? 0.0 : v[v.size() / 2];
}

double minimum(const std::vector<double>& v) { return v.empty() ? 0.0 : *std::min_element(v.begin(), v.end()); }

// The 1-minute load average (2 shared cores: timings compare only within one run).
double loadAverage() {
  double l[1] = {0.0};
  return getloadavg(l, 1) == 1 ? l[0] : -1.0;
}

// User + system CPU time of this process, all threads.
double processCpuMs() {
  rusage u{};
  getrusage(RUSAGE_SELF, &u);
  const auto ms = [](const timeval& t) { return static_cast<double>(t.tv_sec) * 1e3 + static_cast<double>(t.tv_usec) * 1e-3; };
  return ms(u.ru_utime) + ms(u.ru_stime);
}

// The region of interest of the paper's Fig. 10 views ("the pulmonary area ... viewed from the
// top ... zoomed to fit into the viewport"): the cube of side 3/8 of the volume that holds the
// most TF opacity (the sum over its finest voxels of the TF's alpha, searched on a grid of cells
// of 1/32 of the volume's side), seen from above (the world's +y, y up) looking down -y with the
// phantom's z = 0 end at the top of the image, the eye on the cube's vertical axis at the height
// where the cube's top face just fills the 90-degree view (half its side above that face).
struct Roi {
  glm::dvec3 lo{0.0}, hi{0.0};  // the cube, finest voxels
  double alpha_share = 0.0;     // its part of the whole volume's TF opacity
  Pose pose;
};

Expected<Roi> densestRoi(const std::string& spec, const TransferFunction& tf) {
  VR_TRY(auto source, openVolume(spec));
  const VolumeInfo& info = source->info();
  const std::uint32_t n = std::max({info.dims.x, info.dims.y, info.dims.z});
  const std::uint32_t cell = std::max(1u, n / 32);
  const glm::uvec3 cells = (info.dims + glm::uvec3(cell - 1)) / cell;
  const auto index = [&](std::uint32_t x, std::uint32_t y, std::uint32_t z) {
    return (std::size_t(z) * (cells.y + 1) + y) * (cells.x + 1) + x;
  };
  // Alpha summed per cell, then a summed-volume table (one row, column and slice of zeros first).
  std::vector<double> sum(std::size_t(cells.x + 1) * (cells.y + 1) * (cells.z + 1), 0.0);
  std::vector<double> alpha(std::size_t(std::numeric_limits<Scalar>::max()) + 1);
  for (std::size_t v = 0; v < alpha.size(); ++v) alpha[v] = tf.evaluate(info.mapping.toData(double(v))).a;
  std::vector<Scalar> slice(std::size_t(info.dims.x) * info.dims.y);
  for (std::uint32_t z = 0; z < info.dims.z; ++z) {
    VR_TRY_STATUS(source->readSlices(z, 1, slice.data()));
    for (std::uint32_t y = 0; y < info.dims.y; ++y)
      for (std::uint32_t x = 0; x < info.dims.x; ++x)
        sum[index(x / cell + 1, y / cell + 1, z / cell + 1)] += alpha[slice[std::size_t(y) * info.dims.x + x]];
  }
  for (std::uint32_t z = 1; z <= cells.z; ++z)
    for (std::uint32_t y = 1; y <= cells.y; ++y)
      for (std::uint32_t x = 1; x <= cells.x; ++x)
        sum[index(x, y, z)] += sum[index(x - 1, y, z)] + sum[index(x, y - 1, z)] + sum[index(x, y, z - 1)] -
                               sum[index(x - 1, y - 1, z)] - sum[index(x - 1, y, z - 1)] - sum[index(x, y - 1, z - 1)] +
                               sum[index(x - 1, y - 1, z - 1)];
  const auto box = [&](glm::uvec3 a, glm::uvec3 b) {  // cells [a, b)
    return sum[index(b.x, b.y, b.z)] - sum[index(a.x, b.y, b.z)] - sum[index(b.x, a.y, b.z)] - sum[index(b.x, b.y, a.z)] +
           sum[index(a.x, a.y, b.z)] + sum[index(a.x, b.y, a.z)] + sum[index(b.x, a.y, a.z)] - sum[index(a.x, a.y, a.z)];
  };
  const std::uint32_t side = std::max(1u, (3 * ((n + cell - 1) / cell) + 4) / 8);
  const glm::uvec3 s = glm::min(glm::uvec3(side), cells);
  double best = -1.0;
  glm::uvec3 at{0};
  for (std::uint32_t z = 0; z + s.z <= cells.z; ++z)
    for (std::uint32_t y = 0; y + s.y <= cells.y; ++y)
      for (std::uint32_t x = 0; x + s.x <= cells.x; ++x)
        if (const double a = box({x, y, z}, glm::uvec3(x, y, z) + s); a > best) {
          best = a;
          at = {x, y, z};
        }
  Roi roi;
  roi.lo = glm::dvec3(at * cell);
  roi.hi = glm::min(glm::dvec3((at + s) * cell), glm::dvec3(info.dims));
  const double total = box(glm::uvec3(0), cells);
  roi.alpha_share = total > 0 ? best / total : 0.0;
  const glm::dmat4 world = worldFromVoxel(info);
  const glm::dvec3 lo = glm::dvec3(world * glm::dvec4(roi.lo, 1.0)), hi = glm::dvec3(world * glm::dvec4(roi.hi, 1.0));
  const double half = 0.5 * std::max(hi.x - lo.x, hi.z - lo.z);
  roi.pose.position = {0.5 * (lo.x + hi.x), hi.y + half, 0.5 * (lo.z + hi.z)};
  roi.pose.orientation = glm::angleAxis(-0.5 * glm::pi<double>(), glm::dvec3(1.0, 0.0, 0.0));
  return roi;
}

// Renders one phantom's rows; its converged cut (bricks per level) goes into `cut_json`.
Expected<std::vector<Measured>> runPhantom(const Context& ctx, const BenchRenderOptions& o, const std::string& phantom,
                                           std::uint32_t width, std::uint32_t height, nlohmann::json& cut_json) {
  const std::string spec = phantom + ":" + std::to_string(o.volume);
  const std::filesystem::path store_path =
      std::filesystem::path(o.dir) /
      ("volroam-bench-render-" + phantom + "-" + std::to_string(o.volume) + "-b" + std::to_string(o.brick) + ".vrs");
  if (!std::filesystem::exists(store_path) || !BrickStore::open(store_path)) {
    VR_TRY(auto source, openVolume(spec));
    VR_TRY_STATUS(buildBrickStore(*source, store_path, {.brick_size = o.brick}));
  }
  VR_TRY(auto store, BrickStore::open(store_path));
  VR_TRY(auto tf, TransferFunction::load(scenesDir() + "/tf/" + phantom + ".json"));
  VR_TRY(auto renderer, Renderer::create(ctx, *store, tf,
                                         {.width = width, .height = height,
                                          .atlas = {.max_bricks = o.budget, .max_uploads = o.budget},
                                          .plain_volume = true, .preintegration = true,
                                          .preint_h0 = std::min(0.125f, o.step)}));
  const glm::dquat tilt = glm::angleAxis(0.15, glm::normalize(glm::dvec3(1.0, 1.0, 0.0)));
  Pose pose{tilt * glm::dvec3(0.0, 0.0, 1.0), tilt};
  if (o.view == "roi") {
    VR_TRY(const Roi roi, densestRoi(spec, tf));
    pose = roi.pose;
    std::printf("\nview roi: the cube of voxels [%g, %g) x [%g, %g) x [%g, %g) holds %.1f%% of the TF opacity; "
                "pose %.4f,%.4f,%.4f,%.7f,%.7f,%.7f,%.7f\n",
                roi.lo.x, roi.hi.x, roi.lo.y, roi.hi.y, roi.lo.z, roi.hi.z, 100.0 * roi.alpha_share, pose.position.x,
                pose.position.y, pose.position.z, pose.orientation.x, pose.orientation.y, pose.orientation.z,
                pose.orientation.w);
  }
  const StereoView view = stereoView(pose, double(width) / height);
  CutSession session(*store, tf, {.max_bricks = o.budget, .max_uploads = o.budget});
  for (int f = 0; f < 60; ++f) {
    const CutDelta d = o.frusta ? session.step(pose, view) : session.step(pose);
    if (f > 0 && d.entered.empty() && d.left.empty()) break;
  }
  const std::vector<std::uint32_t> cut = session.cut();
  // Bricks of the cut per level: how much of it LOD-adaptive steps can take coarsely.
  std::vector<std::size_t> per_level(store->layout().finest() + 1, 0);
  for (std::uint32_t id : cut) ++per_level[store->layout().node(id).level];
  std::string levels;
  for (std::size_t l = 0; l < per_level.size(); ++l)
    if (per_level[l]) levels += (levels.empty() ? "" : ", ") + std::to_string(per_level[l]) + " at " + std::to_string(l);
  cut_json = {{"phantom", phantom}, {"nodes", store->layout().nodeCount()}, {"finest_level", store->layout().finest()},
              {"bricks", cut.size()}, {"bricks_per_level", per_level}};
  std::printf("\n%s: %u^3, bricks %u^3, %zu nodes, cut of %zu bricks (%s; levels 0..%d), %ux%u per eye, step %.3g voxels\n",
              spec.c_str(), o.volume, o.brick, store->layout().nodeCount(), cut.size(), levels.c_str(),
              store->layout().finest(), width, height, static_cast<double>(o.step));
  std::vector<Config> list = configs(o.step);
  if (!o.only.empty())
    std::erase_if(list, [&](const Config& c) { return std::find(o.only.begin(), o.only.end(), c.name) == o.only.end(); });
  // The side-by-side cut: the finest level where the next coarser level's brick x coordinate is
  // even, that coarser level where it is odd (one flat LOD border per pair), with its own atlas.
  // Built only when a row draws it: at 512^3 its atlas holds thousands of bricks.
  const OctreeLayout& layout = store->layout();
  std::vector<std::uint32_t> side_cut, finer_cut, coarser_cut;
  std::unique_ptr<Renderer> side_renderer;
  std::vector<std::uint8_t> side_mask;
  if (std::any_of(list.begin(), list.end(), [](const Config& c) { return c.cut != Config::Cut::Converged; })) {
    const CutTree tree = CutTree::fromLayout(layout, store->distortions(tf), store->transparency(tf));
    for (std::uint32_t id : levelCut(layout, tree, layout.finest() - 1)) {
      const OctreeNode& n = layout.node(id);
      if (n.coord.x % 2 == 1) {
        side_cut.push_back(id);
        continue;
      }
      for (std::uint32_t c = n.first_child; c < n.first_child + n.child_count; ++c)
        if (!tree.transparent(c)) side_cut.push_back(c);
    }
    finer_cut = levelCut(layout, tree, layout.finest());
    coarser_cut = levelCut(layout, tree, layout.finest() - 1);
    const auto side_slots = static_cast<std::uint32_t>(std::max({side_cut.size(), finer_cut.size(), coarser_cut.size()}));
    VR_TRY(side_renderer, Renderer::create(ctx, *store, tf,
                                           {.width = width, .height = height,
                                            .atlas = {.max_bricks = side_slots, .max_uploads = side_slots}}));
    side_mask = lodBorderMask(*store, side_cut, view, width, height);
    std::printf("side-by-side cut: %zu bricks (levels %d and %d)\n", side_cut.size(), layout.finest() - 1, layout.finest());
  }
  const auto cutOf = [&](Config::Cut c) -> std::span<const std::uint32_t> {
    switch (c) {
      case Config::Cut::SideBySide: return side_cut;
      case Config::Cut::SideFinest: return finer_cut;
      case Config::Cut::SideCoarser: return coarser_cut;
      case Config::Cut::Converged: break;
    }
    return cut;
  };
  const std::vector<std::uint8_t> mask = lodBorderMask(*store, cut, view, width, height);
  VR_TRY(auto reference, renderer->render({.cut = {}, .view = view, .settings = referenceSettings(), .plain = true, .readback = true}));

  // Round robin: every round times each configuration once (two frames in flight, the second
  // one's GPU time kept), so load from other processes on the shared cores spreads over all of
  // them instead of hitting a few; the best round is reported, with the median beside it.
  std::vector<std::vector<double>> frame_ms(list.size()), raycast_ms(list.size()), cpu_ms(list.size());
  std::vector<FrameStats> counted(list.size());
  for (std::uint32_t round = 0; round <= o.repeats; ++round)
    for (std::size_t i = 0; i < list.size(); ++i) {
      Renderer& rr = list[i].cut != Config::Cut::Converged ? *side_renderer : *renderer;
      const FrameRequest request{.cut = cutOf(list[i].cut),
                                 .view = view, .settings = list[i].settings, .plain = list[i].plain};
      const double cpu_before = processCpuMs();
      VR_TRY(std::uint64_t first, rr.submit(request));
      VR_TRY(std::uint64_t second, rr.submit(request));
      (void)rr.wait(first);
      const FrameStats st = rr.wait(second).stats;
      const double cpu_per_frame = 0.5 * (processCpuMs() - cpu_before);
      if (round == 0) continue;  // warm-up: pipelines compiled, caches filled
      cpu_ms[i].push_back(cpu_per_frame);
      frame_ms[i].push_back(st.frame_ms);
      raycast_ms[i].push_back(st.raycast_ms);
      counted[i] = st;
    }
  std::vector<Measured> rows;
  for (std::size_t i = 0; i < list.size(); ++i) {
    const bool side = list[i].cut != Config::Cut::Converged;
    FrameRequest shot{.cut = cutOf(list[i].cut), .view = view,
                      .settings = list[i].settings, .plain = list[i].plain, .readback = true};
    VR_TRY(auto image, (side ? *side_renderer : *renderer).render(shot));
    Measured m;
    m.phantom = phantom;
    m.name = list[i].name;
    m.plain = list[i].plain;
    m.frame_ms = minimum(frame_ms[i]);
    m.raycast_ms = minimum(raycast_ms[i]);
    m.median_frame_ms = median(frame_ms[i]);
    m.cpu_ms = minimum(cpu_ms[i]);
    m.fps = 1000.0 / m.frame_ms;
    m.samples = counted[i].samples;
    m.samples_per_s = static_cast<double>(m.samples) / (m.raycast_ms * 1e-3);
    m.simd_passes = counted[i].simd_passes;
    m.simd_entry_passes = counted[i].simd_entry_passes;
    const double slots = static_cast<double>(counted[i].simd_passes) * counted[i].subgroup_size;
    m.lane_use = slots > 0 ? static_cast<double>(counted[i].lane_passes) / slots : 0.0;
    m.de = compareImages(*image.image, *reference.image);
    m.de.per_pixel.clear();
    m.border = compareAtBorder(*image.image, *reference.image, side ? side_mask : mask);
    rows.push_back(m);
  }
  return rows;
}

void printTable(const std::vector<Measured>& rows) {
  std::printf("\n%-8s %-30s %9s %9s %9s %8s %7s %11s %9s %10s %9s %5s %8s %8s %8s %9s %8s\n", "phantom", "configuration",
              "frame ms", "median ms", "cast ms", "CPU ms", "fps", "samples", "Msamp/s", "SIMD pass", "of entry", "lanes",
              "dE mean", "dE p95", "dE max", "border dE", "seam");
  for (const Measured& m : rows)
    std::printf("%-8s %-30s %9.2f %9.2f %9.2f %8.1f %7.2f %11llu %9.1f %10llu %9llu %5.2f %8.3f %8.3f %8.2f %9.3f %8.4f\n",
                m.phantom.c_str(), m.name.c_str(), m.frame_ms, m.median_frame_ms, m.raycast_ms, m.cpu_ms, m.fps,
                static_cast<unsigned long long>(m.samples), m.samples_per_s * 1e-6,
                static_cast<unsigned long long>(m.simd_passes), static_cast<unsigned long long>(m.simd_entry_passes),
                m.lane_use, m.de.mean, m.de.p95, m.de.max,
                m.border.de_mean, m.border.seam);
}

const Measured* find(const std::vector<Measured>& rows, const std::string& phantom, const std::string& name) {
  for (const Measured& m : rows)
    if (m.phantom == phantom && m.name == name) return &m;
  return nullptr;
}

// Each method over constant sampling by four measures: frame time and CPU time (speedups),
// volume samples taken and SIMD passes run (deterministic: what lock-step lanes pay for), for
// the rows whose names end in `suffix`; false when the constant row is missing.
bool methodRatios(const std::vector<Measured>& rows, const std::string& p, const std::string& suffix, nlohmann::json& r) {
  const Measured* constant = find(rows, p, "constant post" + suffix);
  if (!constant) return false;
  const std::pair<const char*, const char*> methods[] = {{"ert", "constant+ert post"},
                                                         {"adaptive_lod", "adaptive-lod post"},
                                                         {"adaptive_opacity", "adaptive-opacity post"},
                                                         {"adaptive_lod_ert", "adaptive-lod+ert post"}};
  const auto over = [](double base, double value) { return value > 0 ? base / value : 0.0; };
  for (const auto& [key, name] : methods) {
    const Measured* m = find(rows, p, name + suffix);
    const std::string k = key;
    r[k + "_speedup"] = m ? over(constant->frame_ms, m->frame_ms) : 0.0;
    r[k + "_cpu_speedup"] = m ? over(constant->cpu_ms, m->cpu_ms) : 0.0;
    r[k + "_sample_reduction"] = m ? over(double(constant->samples), double(m->samples)) : 0.0;
    r[k + "_simd_pass_reduction"] = m ? over(double(constant->simd_passes), double(m->simd_passes)) : 0.0;
  }
  return true;
}

// One measure of methodRatios' four methods as "ERT 1.05x, LOD 2.09x, ...", "-" for a method
// whose row was not run (its ratio is 0); `long_names` labels the adaptive methods in full.
std::string ratioList(const nlohmann::json& r, const std::string& measure, bool long_names = false) {
  const std::tuple<const char*, const char*, const char*> methods[] = {{"ert", "ERT", "ERT"},
                                                                       {"adaptive_lod", "LOD", "adaptive-LOD"},
                                                                       {"adaptive_opacity", "opacity", "adaptive-opacity"},
                                                                       {"adaptive_lod_ert", "LOD+ERT", "LOD+ERT"}};
  std::string out;
  for (const auto& [key, name, long_name] : methods) {
    const double v = r[std::string(key) + "_" + measure].get<double>();
    char buf[64];
    if (v > 0)
      std::snprintf(buf, sizeof(buf), "%s %.2fx", long_names ? long_name : name, v);
    else
      std::snprintf(buf, sizeof(buf), "%s -", long_names ? long_name : name);
    out += (out.empty() ? "" : ", ") + std::string(buf);
  }
  return out;
}

nlohmann::json ratios(const std::vector<Measured>& rows, const std::vector<std::string>& phantoms) {
  nlohmann::json j = nlohmann::json::array();
  for (const std::string& p : phantoms) {
    const Measured* constant = find(rows, p, "constant post");
    const Measured* plain = find(rows, p, "plain-texture constant post");
    if (!constant) continue;
    nlohmann::json r{{"phantom", p}};
    methodRatios(rows, p, "", r);
    // Without the plain-texture row (--configs) the ratio is 0, and its line is left out.
    r["bricked_over_plain_samples_per_s"] = plain ? constant->samples_per_s / plain->samples_per_s : 0.0;
    std::printf("%s: frame time over constant: %s;\n  CPU time over constant: %s;\n  samples over constant: %s;\n"
                "  SIMD passes over constant: %s\n",
                p.c_str(), ratioList(r, "speedup", true).c_str(), ratioList(r, "cpu_speedup").c_str(),
                ratioList(r, "sample_reduction").c_str(), ratioList(r, "simd_pass_reduction").c_str());
    if (plain)
      std::printf("%s: bricked samples/s = %.2f of the plain ray march\n", p.c_str(),
                  r["bricked_over_plain_samples_per_s"].get<double>());
    // The same without the empty-space skip or the occupied-box clip, and what each gains per
    // method (CPU time).
    const std::tuple<const char*, const char*, const char*> variants[] = {
        {" skip:off", "empty_space_skip", "the empty-space skip"}, {" clip:off", "occupied_box_clip", "the occupied-box clip"}};
    for (const auto& [suffix, key, what] : variants) {
      nlohmann::json off;
      if (!methodRatios(rows, p, suffix, off)) continue;
      r[std::string("without_") + key] = off;
      std::printf("%s without %s: CPU time over constant: %s;\n  samples over constant: %s;\n"
                  "  SIMD passes over constant: %s\n",
                  p.c_str(), what, ratioList(off, "cpu_speedup").c_str(), ratioList(off, "sample_reduction").c_str(),
                  ratioList(off, "simd_pass_reduction").c_str());
      std::string gains;
      for (const char* name : {"constant post", "constant+ert post", "adaptive-opacity post", "adaptive-opacity+ert post",
                               "adaptive-lod post", "adaptive-lod+ert post"}) {
        const Measured* a = find(rows, p, name);
        const Measured* b = find(rows, p, std::string(name) + suffix);
        if (!a || !b || a->cpu_ms <= 0) continue;
        const double gain = b->cpu_ms / a->cpu_ms;
        r[std::string(key) + "_cpu_speedup"][name] = gain;
        char buf[96];
        std::snprintf(buf, sizeof(buf), "%s%s %.2fx", gains.empty() ? "" : ", ", name, gain);
        gains += buf;
      }
      std::printf("%s: %s's CPU-time gain: %s\n", p.c_str(), what, gains.c_str());
    }
    j.push_back(r);
  }
  return j;
}

void chart(const std::vector<Measured>& rows, const std::vector<std::string>& phantoms, const std::string& png) {
  std::ostringstream s;
  s << "set terminal png size 900,560 font ',10' noenhanced\nset output '" << png << "'\n"
    << "set xlabel 'GPU frame time (ms, lavapipe, 2 cores)'\nset ylabel 'mean dE vs reference (CIELUV)'\n"
    << "set grid\nset key top right\nset title 'Ray casting: frame time vs error, one point per configuration'\n";
  for (std::size_t p = 0; p < phantoms.size(); ++p) {
    s << "$d" << p << " << EOD\n";
    for (const Measured& m : rows)
      if (m.phantom == phantoms[p]) {
        std::string label = m.name;
        std::replace(label.begin(), label.end(), ' ', '_');
        s << m.frame_ms << " " << m.de.mean << " " << label << "\n";
      }
    s << "EOD\n";
  }
  s << "plot ";
  for (std::size_t p = 0; p < phantoms.size(); ++p)
    s << (p ? ", " : "") << "$d" << p << " using 1:2 with points pt " << (p + 5) << " ps 1.4 title '" << phantoms[p]
      << "', $d" << p << " using 1:2:3 with labels font ',7' offset 0.8,0.4 left notitle";
  s << "\n";
  if (runGnuplot(s.str())) std::printf("\nchart: %s\n", png.c_str());
}

int runBench(const BenchRenderOptions& o) {
  std::uint32_t width = 0, height = 0;
  if (std::sscanf(o.size.c_str(), "%ux%u", &width, &height) != 2 || width < 8 || height < 8 || width > 4096 || height > 4096)
    return fail("--size: '" + o.size + "' is not WxH with 8 <= W, H <= 4096");
  auto ctx = Context::create({});
  if (!ctx) return fail(ctx.error().message);
  std::printf("bench render: %s\nmachine: %s\ndevice: %s\n", commandLine().c_str(), machineDescription().c_str(),
              (*ctx)->deviceDescription().c_str());
  const double load_before = loadAverage();
  std::printf("load average at the start: %.2f\n", load_before);
  if (o.view != "default" && o.view != "roi") return fail("--view: '" + o.view + "' is not default or roi");
  std::vector<Measured> rows;
  for (const std::string& phantom : o.phantoms) {
    if (phantom != "angio" && phantom != "head") return fail("--phantoms: '" + phantom + "' is not angio or head");
  }
  const std::vector<Config> all = configs(o.step);
  for (const std::string& name : o.only)
    if (std::none_of(all.begin(), all.end(), [&](const Config& c) { return c.name == name; }))
      return fail("--configs: '" + name + "' is not a configuration (see the table's names)");
  nlohmann::json cuts = nlohmann::json::array();
  for (const std::string& phantom : o.phantoms) {
    nlohmann::json cut;
    auto r = runPhantom(**ctx, o, phantom, width, height, cut);
    if (!r) return fail(r.error().message);
    rows.insert(rows.end(), r->begin(), r->end());
    cuts.push_back(cut);
  }
  const double load_after = loadAverage();
  printTable(rows);
  std::printf("\nload average at the start %.2f, at the end %.2f\n", load_before, load_after);
  const nlohmann::json ratio = ratios(rows, o.phantoms);
  const std::string png = o.chart.empty()
                              ? (std::filesystem::path(scenesDir()).parent_path() / "docs/charts/render.png").string()
                              : o.chart;
  chart(rows, o.phantoms, png);
  if (!o.json.empty()) {
    nlohmann::json j{{"command", commandLine()}, {"machine", machineDescription()},
                     {"device", (*ctx)->deviceDescription()}, {"size_per_eye", o.size},
                     {"volume", o.volume}, {"brick_size", o.brick}, {"budget_bricks", o.budget}, {"step_voxels", o.step},
                     {"repeats", o.repeats}, {"view", o.view}, {"cut_frusta", o.frusta}, {"load_average_start", load_before},
                     {"load_average_end", load_after}, {"cuts", cuts}, {"ratios", ratio}, {"rows", nlohmann::json::array()}};
    for (const Measured& m : rows)
      j["rows"].push_back({{"phantom", m.phantom}, {"configuration", m.name}, {"plain", m.plain},
                           {"frame_ms", m.frame_ms}, {"cpu_ms", m.cpu_ms}, {"median_frame_ms", m.median_frame_ms}, {"raycast_ms", m.raycast_ms}, {"fps", m.fps},
                           {"samples", m.samples}, {"samples_per_s", m.samples_per_s},
                           {"simd_passes", m.simd_passes}, {"simd_entry_passes", m.simd_entry_passes}, {"lane_use", m.lane_use},
                           {"de_mean", m.de.mean}, {"de_p95", m.de.p95}, {"de_max", m.de.max},
                           {"border_pixels", m.border.pixels}, {"border_de_mean", m.border.de_mean},
                           {"border_de_p95", m.border.de_p95}, {"border_seam", m.border.seam}});
    const Status s = writeJsonAtomically(o.json, j);
    if (!s) return fail(s.error().message);
  }
  return 0;
}

const BenchRegistrar reg("render", [](CLI::App& bench, int& exit_code) {
  auto o = std::make_shared<BenchRenderOptions>();
  CLI::App* cmd = bench.add_subcommand("render", "Ray casting: fps and dE per sampling / ERT / classification, and the plain-texture baseline (Table 4)");
  cmd->add_option("--json", o->json, "Write the results as JSON");
  cmd->add_option("--size", o->size, "Pixels per eye, WxH")->capture_default_str();
  cmd->add_option("--phantoms", o->phantoms, "Phantoms (angio, head)")->delimiter(',')->capture_default_str();
  cmd->add_option("--configs", o->only, "Only these configurations, comma-separated (default: all)")->delimiter(',');
  cmd->add_option("--volume", o->volume, "Cube edge of the phantoms in voxels")->capture_default_str()->check(CLI::Range(16u, 1024u));
  cmd->add_option("--brick", o->brick, "Brick edge in samples, one-sample apron included (as preprocess --brick)")
      ->capture_default_str()
      ->check(CLI::Range(4u, 256u));
  cmd->add_option("--budget", o->budget, "N: bricks of the cut")->capture_default_str()->check(CLI::Range(1u, 1u << 16));
  cmd->add_option("--repeats", o->repeats, "Timed frames per configuration (median reported)")->capture_default_str()->check(CLI::Range(1u, 1000u));
  cmd->add_option("--step", o->step, "Base step in finest voxels")->capture_default_str()->check(CLI::Range(0.05f, 8.0f));
  cmd->add_option("--view", o->view,
                  "default: 1 m in front of the volume; roi: from the top (+y), the cube of 3/8 of the volume's side "
                  "with the most TF opacity filling the view (the paper's zoomed region of interest)")
      ->capture_default_str();
  cmd->add_flag("--frusta", o->frusta, "The cut update leaves nodes outside both eyes' frusta unsplit (as the frame loop)");
  cmd->add_option("--dir", o->dir, "Folder for the phantoms' stores")->capture_default_str();
  cmd->add_option("--chart", o->chart, "PNG chart path (default docs/charts/render.png in the source tree)");
  cmd->callback([o, &exit_code] {
    try {
      exit_code = runBench(*o);
    } catch (const VulkanError& e) {
      exit_code = fail(std::string("Vulkan: ") + e.what());
    }
  });
});

}  // namespace
}  // namespace volroam::app
