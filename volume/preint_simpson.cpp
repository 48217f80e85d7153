// The adaptive-Simpson side of pre-integration: the TF as linear segments, the segment
// integrator (ground truth and Lum's small integrals), the reference builder, and Lum, Wilson &
// Ma's sliding window with and without sharing pieces between slices.
#include <algorithm>
#include <atomic>
#include <cmath>
#include <limits>
#include <map>
#include <numeric>
#include <thread>

#include <glm/common.hpp>

#include "volume/preint_detail.h"

namespace volroam::preint {

PiecewiseTf::PiecewiseTf(const TransferFunction& tf) : reference_(tf.opacityReferenceVoxels()) {
  const auto& p = tf.points();
  const double inf = std::numeric_limits<double>::infinity();
  segments_.push_back({-inf, p.front().value, p.front().rgba, p.front().rgba});
  for (std::size_t i = 0; i + 1 < p.size(); ++i) {
    if (p[i + 1].value > p[i].value)
      segments_.push_back({p[i].value, p[i + 1].value, p[i].rgba, p[i + 1].rgba});
  }
  segments_.push_back({p.back().value, inf, p.back().rgba, p.back().rgba});
  for (const auto& s : segments_) starts_.push_back(s.s0);
}

int PiecewiseTf::segmentAt(double s) const {
  const auto it = std::upper_bound(starts_.begin(), starts_.end(), s);
  return static_cast<int>(it - starts_.begin()) - 1;
}

glm::dvec4 PiecewiseTf::evalIn(int seg, double s) const {
  const TfSegment& g = segments_[static_cast<std::size_t>(seg)];
  if (!std::isfinite(g.s0) || !std::isfinite(g.s1)) return g.rgba0;
  const double t = std::clamp((s - g.s0) / (g.s1 - g.s0), 0.0, 1.0);
  return g.rgba0 + (g.rgba1 - g.rgba0) * t;
}

double PiecewiseTf::tauOf(double alpha) const {
  return -std::log1p(-std::min(alpha, kMaxAlpha)) / reference_;
}

void PiecewiseTf::breakpoints(double lo, double hi, std::vector<double>& out) const {
  out.clear();
  auto it = std::upper_bound(starts_.begin(), starts_.end(), lo);
  for (; it != starts_.end() && *it < hi; ++it) out.push_back(*it);
}

Piece homogeneous(const TransferFunction& tf, double s, double h) {
  const glm::dvec4 c = tf.evaluate(s);
  const double alpha = -std::expm1(-tf.extinction(s) * h);
  return {c.r * alpha, c.g * alpha, c.b * alpha, 1.0 - alpha};
}

namespace {

struct Sample {
  double tau = 0.0;
  glm::dvec3 ct{0.0};  // colour * tau
};

// Colour and optical depth of a stretch, with its transmittance-weighted error estimates.
struct Stretch {
  glm::dvec3 c{0.0};
  double od = 0.0;
};

Stretch join(const Stretch& front, const Stretch& back) {
  return {front.c + std::exp(-front.od) * back.c, front.od + back.od};
}

// Adaptive Simpson on one TF segment: x in [0,1] runs along the whole segment (s = s_f + x ds),
// t = x h. Each panel's colour integral uses the optical depth to its midpoint from the
// quadratic through its three samples, so a panel is a self-contained 4th-order estimate and the
// halves compose exactly like pieces of ray.
class SegmentIntegrator {
 public:
  SegmentIntegrator(const PiecewiseTf& tf, double s_f, double ds, double h, double tol,
                    int min_depth)
      : tf_(tf), s_f_(s_f), ds_(ds), h_(h), tol_(tol), min_depth_(min_depth) {}

  Stretch run(int seg, double a, double b, double t_front) {
    seg_ = seg;
    const Sample fa = sample(a), fm = sample(0.5 * (a + b)), fb = sample(b);
    return refine(a, b, fa, fm, fb, panel(a, b, fa, fm, fb), t_front, 0);
  }

 private:
  Sample sample(double x) const {
    const glm::dvec4 rgba = tf_.evalIn(seg_, s_f_ + x * ds_);
    const double tau = tf_.tauOf(rgba.a);
    return {tau, glm::dvec3(rgba) * tau};
  }

  Stretch panel(double a, double b, const Sample& fa, const Sample& fm, const Sample& fb) const {
    const double len = (b - a) * h_;
    const double od = len / 6.0 * (fa.tau + 4.0 * fm.tau + fb.tau);
    const double od_mid = std::max(0.0, len * (5.0 * fa.tau + 8.0 * fm.tau - fb.tau) / 24.0);
    const glm::dvec3 c = len / 6.0 * (fa.ct + 4.0 * std::exp(-od_mid) * fm.ct + std::exp(-od) * fb.ct);
    return {c, od};
  }

  Stretch refine(double a, double b, const Sample& fa, const Sample& fm, const Sample& fb,
                 const Stretch& whole, double t_front, int depth) {
    const double m = 0.5 * (a + b);
    if (t_front < 1e-3 * tol_) return whole;  // nothing behind this point is visible
    const Sample fl = sample(0.5 * (a + m)), fr = sample(0.5 * (m + b));
    const Stretch left = panel(a, m, fa, fl, fm), right = panel(m, b, fm, fr, fb);
    const Stretch fine = join(left, right);
    const glm::dvec3 dc = glm::abs(fine.c - whole.c);
    const double err = t_front * std::max({dc.x, dc.y, dc.z, std::abs(fine.od - whole.od)});
    // The floor keeps rounding noise on tiny intervals from forcing endless refinement.
    const double allowed = 15.0 * std::max(tol_ * (b - a), 1e-15);
    if ((depth >= min_depth_ && err <= allowed) || depth >= 40) return fine;
    const Stretch l = refine(a, m, fa, fl, fm, left, t_front, depth + 1);
    const Stretch r = refine(m, b, fm, fr, fb, right, t_front * std::exp(-l.od), depth + 1);
    return join(l, r);
  }

  const PiecewiseTf& tf_;
  double s_f_, ds_, h_, tol_;
  int min_depth_;
  int seg_ = 0;
};

Piece integrateWithDepth(const PiecewiseTf& tf, double s_f, double s_b, double h, double tol,
                         int min_depth) {
  const double ds = s_b - s_f;
  if (ds == 0.0) {
    const glm::dvec4 rgba = tf.evalIn(tf.segmentAt(s_f), s_f);
    const double alpha = -std::expm1(-tf.tauOf(rgba.a) * h);
    return {rgba.r * alpha, rgba.g * alpha, rgba.b * alpha, 1.0 - alpha};
  }
  thread_local std::vector<double> cuts;
  tf.breakpoints(std::min(s_f, s_b), std::max(s_f, s_b), cuts);
  thread_local std::vector<double> xs;
  xs.assign(1, 0.0);
  if (ds > 0.0) {
    for (double c : cuts) xs.push_back((c - s_f) / ds);
  } else {
    for (auto it = cuts.rbegin(); it != cuts.rend(); ++it) xs.push_back((*it - s_f) / ds);
  }
  xs.push_back(1.0);
  SegmentIntegrator integrator(tf, s_f, ds, h, tol, min_depth);
  Stretch total;
  for (std::size_t i = 0; i + 1 < xs.size(); ++i) {
    const double a = xs[i], b = xs[i + 1];
    if (!(b > a)) continue;
    const int seg = tf.segmentAt(s_f + 0.5 * (a + b) * ds);
    total = join(total, integrator.run(seg, a, b, std::exp(-total.od)));
  }
  return {total.c.r, total.c.g, total.c.b, std::exp(-total.od)};
}

}  // namespace

Piece integrateSegment(const PiecewiseTf& tf, double s_f, double s_b, double h, double tolerance) {
  return integrateWithDepth(tf, s_f, s_b, h, tolerance, 2);
}

void storeEntry(PreintTable& table, int slice, int i_f, int i_b, const Piece& p) {
  float* e = table.entryPtr(slice, i_f, i_b);
  e[0] = static_cast<float>(p.r);
  e[1] = static_cast<float>(p.g);
  e[2] = static_cast<float>(p.b);
  e[3] = static_cast<float>(1.0 - p.t);
}

void storeDiagonal(PreintTable& table, int slice, int d, const std::vector<Piece>& up,
                   const std::vector<Piece>& down) {
  const int n = table.n();
  VR_CHECK(d >= 1 && d < n && up.size() == static_cast<std::size_t>(n - d) && down.size() == up.size(),
           "storeDiagonal: diagonal and window count disagree");
  // Checked once above; the hot loop steps along the diagonal by raw pointer.
  const std::ptrdiff_t step = 4 * (n + 1);
  float* a = table.entryPtr(slice, 0, d);
  float* b = table.entryPtr(slice, n - 1, n - 1 - d);
  auto put = [](float* e, const Piece& p) {
    e[0] = static_cast<float>(p.r);
    e[1] = static_cast<float>(p.g);
    e[2] = static_cast<float>(p.b);
    e[3] = static_cast<float>(1.0 - p.t);
  };
  for (std::size_t i = 0; i < up.size(); ++i, a += step, b -= step) {
    put(a, up[i]);
    put(b, down[i]);
  }
}

void buildReference(const TransferFunction& tf, const PreintSlices& slices, PreintTable& table,
                    int threads) {
  const PiecewiseTf ptf(tf);
  const int n = table.n();
  const int rows = table.slices() * n;
  std::atomic<int> next{0};
  auto work = [&] {
    for (int row = next++; row < rows; row = next++) {
      const int slice = row / n, i_b = row % n;
      const double h = slices.h[static_cast<std::size_t>(slice)];
      for (int i_f = 0; i_f < n; ++i_f) {
        const Piece p = i_f == i_b ? homogeneous(tf, table.node(i_f), h)
                                   : integrateSegment(ptf, table.node(i_f), table.node(i_b), h, 5e-9);
        storeEntry(table, slice, i_f, i_b, p);
      }
    }
  };
  std::vector<std::thread> pool;
  for (int t = 1; t < threads; ++t) pool.emplace_back(work);
  work();
  for (auto& t : pool) t.join();
}

void lumWindow(const std::vector<Piece>& pieces, int d, std::vector<Piece>& out) {
  const int count = static_cast<int>(pieces.size());
  out.resize(static_cast<std::size_t>(count - d + 1));
  Piece w;
  for (int i = 0; i < d; ++i) w = over(w, pieces[static_cast<std::size_t>(i)]);
  out[0] = w;
  for (int i = 1; i + d <= count; ++i) {
    // Remove the front piece: w = front o rest, so rest = (w - front) / T_front.
    const Piece& f = pieces[static_cast<std::size_t>(i - 1)];
    const Piece rest{(w.r - f.r) / f.t, (w.g - f.g) / f.t, (w.b - f.b) / f.t, w.t / f.t};
    w = over(rest, pieces[static_cast<std::size_t>(i + d - 1)]);
    out[static_cast<std::size_t>(i)] = w;
  }
}

namespace {

// Lum's small integrals: one piece per bin, forward (s_k -> s_k+1) and backward (listed from the
// top bin down, so a window over them runs from high s to low s), by adaptive Simpson to 7 exact
// decimals, as the seed paper computes them.
void lumPieces(const PiecewiseTf& ptf, const PreintTable& table, double l, std::vector<Piece>& fwd,
               std::vector<Piece>& bwd) {
  const int bins = table.n() - 1;
  fwd.resize(static_cast<std::size_t>(bins));
  bwd.resize(static_cast<std::size_t>(bins));
  for (int k = 0; k < bins; ++k) {
    fwd[static_cast<std::size_t>(k)] =
        integrateWithDepth(ptf, table.node(k), table.node(k + 1), l, 5e-8, 0);
    const int top = bins - 1 - k;
    bwd[static_cast<std::size_t>(k)] =
        integrateWithDepth(ptf, table.node(top + 1), table.node(top), l, 5e-8, 0);
  }
}

void storeHomogeneous(const TransferFunction& tf, PreintTable& table, int slice, double h) {
  for (int i = 0; i < table.n(); ++i) storeEntry(table, slice, i, i, homogeneous(tf, table.node(i), h));
}

}  // namespace

void buildLum(const TransferFunction& tf, const PreintSlices& slices, PreintTable& table,
              bool reuse) {
  const PiecewiseTf ptf(tf);
  const int n = table.n();
  std::vector<Piece> fwd, bwd, up, down;
  for (int j = 0; j < table.slices(); ++j) storeHomogeneous(tf, table, j, slices.h[static_cast<std::size_t>(j)]);
  if (!reuse) {
    for (int j = 0; j < table.slices(); ++j) {
      for (int d = 1; d < n; ++d) {
        lumPieces(ptf, table, slices.h[static_cast<std::size_t>(j)] / d, fwd, bwd);
        lumWindow(fwd, d, up);
        lumWindow(bwd, d, down);
        storeDiagonal(table, j, d, up, down);
      }
    }
    return;
  }
  // A piece depends only on the bin and the rate h / d = h_unit * m / d: group (slice, d) by the
  // reduced fraction and compute each group's pieces once.
  std::map<std::pair<int, int>, std::vector<std::pair<int, int>>> groups;
  for (int j = 0; j < table.slices(); ++j) {
    const int m = slices.multiplier[static_cast<std::size_t>(j)];
    for (int d = 1; d < n; ++d) {
      const int g = std::gcd(m, d);
      groups[{m / g, d / g}].push_back({j, d});
    }
  }
  for (const auto& [rate, members] : groups) {
    lumPieces(ptf, table, slices.h_unit * rate.first / rate.second, fwd, bwd);
    for (const auto& [j, d] : members) {
      lumWindow(fwd, d, up);
      lumWindow(bwd, d, down);
      storeDiagonal(table, j, d, up, down);
    }
  }
}

}  // namespace volroam::preint
