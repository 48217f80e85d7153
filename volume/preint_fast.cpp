// The fast exact builder. Three ideas, none of which divides by a transmittance:
// 1. Per-bin pieces in O(1): inside a cell where alpha and colour are linear, integration by parts
//    gives C = c0 - c1 T + (c1 - c0) J with J = int_0^1 exp(-l Phi(v)) dv, Phi the cell's optical
//    depth per unit length (closed form for tau = -ln(1 - alpha)). Phi at the Gauss nodes does not
//    depend on l, so it is computed once per bin; J is then a 4-point Gauss-Legendre sum. Cells
//    whose optical depth at this l is large are split into parts of depth <= kZpart (8-point Gauss).
// 2. A diagonal's windows by block suffix/prefix composites: 3 compositing steps per entry.
// 3. A (slice, diagonal) whose multiplier and diagonal share a prime p is p entries of the slice
//    with multiplier m/p composited (for p = 2: the table for 2h from the table for h through the
//    midpoint), so only coprime (m, d) pairs need pieces.
#include <algorithm>
#include <atomic>
#include <cmath>
#include <numeric>
#include <thread>

#include "volume/preint_detail.h"

namespace volroam::preint {
namespace {

constexpr int kQ = 4;
// Gauss-Legendre nodes and weights on [0, 1].
constexpr double kNode[kQ] = {0.5 - 0.5 * 0.8611363115940526, 0.5 - 0.5 * 0.3399810435848563,
                              0.5 + 0.5 * 0.3399810435848563, 0.5 + 0.5 * 0.8611363115940526};
constexpr double kWeight[kQ] = {0.5 * 0.3478548451374538, 0.5 * 0.6521451548625461,
                                0.5 * 0.6521451548625461, 0.5 * 0.3478548451374538};
// Largest optical depth of one 4-point Gauss cell. Chosen by measurement against the reference,
// not by the pure-exponential error bound: with tau curving inside the cell, Z = 1 gave errors of
// 1e-6 on the high-frequency bench TF, Z = 0.5 gives 1.8e-7, Z = 0.25 1.2e-7 (float resolution).
constexpr double kZmax = 0.5;
// Pieces whose transmittance falls below this are opaque: what lies behind changes no entry by
// more than this, far below float resolution.
constexpr double kOpaque = 1e-12;

// 1 - log1p(r) / r, accurate for small r.
double oneMinusLogRatio(double r) {
  if (std::abs(r) < 1e-3) return r * (0.5 - r * (1.0 / 3.0 - r * (0.25 - r * (0.2 - r / 6.0))));
  return 1.0 - std::log1p(r) / r;
}

struct Cell {
  double w = 0.0;  // fraction of the bin
  glm::dvec3 c0{0.0}, c1{0.0};
  double a0 = 0.0, a1 = 0.0;  // alpha at both ends, clamped like extinction()
  double phi1 = 0.0;          // optical depth of the whole cell per unit piece length
  double phi[kQ] = {};        // optical depth from the cell start to each Gauss node
  bool constant_alpha = false, constant_colour = false;
};

struct Bin {
  std::vector<Cell> cells;
  bool clear = true;  // no extinction anywhere: the piece is (0, T = 1) for every l
};

// Optical depth per unit piece length from the cell start to v in [0, 1]: the exact integral of
// -ln(1 - alpha) with alpha linear, w v (1 - log1p(r)/r - ln(1 - alpha(v))), r = (a0 - a)/(1 - a0).
double cellPhi(const Cell& c, double v, double reference) {
  const double a = c.a0 + (c.a1 - c.a0) * v;
  const double r = (c.a0 - a) / (1.0 - c.a0);
  return c.w * v * (oneMinusLogRatio(r) - std::log1p(-a)) / reference;
}

// tau = -ln(1 - alpha) has a log singularity where alpha would reach 1, which limits the Gauss
// rule when it lies within a few cell lengths. Grade the cell geometrically in y = 1 - alpha so
// that |dy| <= y_min / kGrade inside each part: the singularity is then >= kGrade part lengths away.
constexpr double kGrade = 3.0;
void gradeAlpha(double a0, double a1, double x0, double x1, std::vector<double>& cuts) {
  const double y0 = 1.0 - std::min(a0, kMaxAlpha), y1 = 1.0 - std::min(a1, kMaxAlpha);
  if (y0 == y1) return;
  const double ratio = std::max(y0, y1) / std::min(y0, y1);
  const int parts = static_cast<int>(std::ceil(std::log(ratio) / std::log1p(1.0 / kGrade)));
  for (int m = 1; m < parts; ++m) {
    const double y = y0 * std::pow(y1 / y0, static_cast<double>(m) / parts);
    cuts.push_back(x0 + (y - y0) / (y1 - y0) * (x1 - x0));
  }
}

Cell makeCell(const glm::dvec4& lo, const glm::dvec4& hi, double w, double reference) {
  Cell c;
  c.w = w;
  c.c0 = glm::dvec3(lo);
  c.c1 = glm::dvec3(hi);
  c.a0 = std::min(lo.a, kMaxAlpha);
  c.a1 = std::min(hi.a, kMaxAlpha);
  c.constant_alpha = c.a0 == c.a1;
  c.constant_colour = c.c0 == c.c1;
  c.phi1 = cellPhi(c, 1.0, reference);
  for (int q = 0; q < kQ; ++q) c.phi[q] = cellPhi(c, kNode[q], reference);
  return c;
}

// The bin from node value lo to hi, as cells in the order a ray traversing it meets them.
Bin makeBin(const PiecewiseTf& tf, double lo, double hi, bool reversed) {
  std::vector<double> xs, cuts;
  tf.breakpoints(lo, hi, xs);
  xs.insert(xs.begin(), lo);
  xs.push_back(hi);
  Bin bin;
  for (std::size_t i = 0; i + 1 < xs.size(); ++i) {
    const double x0 = xs[i], x1 = xs[i + 1];
    if (!(x1 > x0)) continue;
    const int seg = tf.segmentAt(0.5 * (x0 + x1));
    const glm::dvec4 r0 = tf.evalIn(seg, x0), r1 = tf.evalIn(seg, x1);
    cuts.assign(1, x0);
    gradeAlpha(r0.a, r1.a, x0, x1, cuts);
    std::sort(cuts.begin() + 1, cuts.end());
    cuts.push_back(x1);
    for (std::size_t p = 0; p + 1 < cuts.size(); ++p) {
      const double u0 = (cuts[p] - x0) / (x1 - x0), u1 = (cuts[p + 1] - x0) / (x1 - x0);
      const glm::dvec4 a = r0 + (r1 - r0) * u0, b = p + 2 == cuts.size() ? r1 : r0 + (r1 - r0) * u1;
      const double w = (cuts[p + 1] - cuts[p]) / (hi - lo);
      bin.cells.push_back(reversed ? makeCell(b, a, w, tf.reference()) : makeCell(a, b, w, tf.reference()));
    }
  }
  if (reversed) std::reverse(bin.cells.begin(), bin.cells.end());
  for (const Cell& c : bin.cells) bin.clear = bin.clear && c.phi1 == 0.0;
  return bin;
}

// An optically thick cell with varying alpha and colour: parts of depth <= kZpart, each by an
// 8-point Gauss rule (its error on exp(-Z v) is ~3e-15 Z^16: ~2e-10 at Z = 2), stopping once the
// cell has become opaque.
constexpr int kQ8 = 8;
constexpr double kX8[4] = {0.1834346424956498, 0.5255324099163290, 0.7966664774136267, 0.9602898564975363};
constexpr double kW8[4] = {0.3626837833783620, 0.3137066458778873, 0.2223810344533745, 0.1012285362903763};
constexpr double kZpart = 2.0;

Piece thickCell(const Cell& c, double l, double z, double reference) {
  const int parts = static_cast<int>(std::ceil(z / kZpart));
  Piece acc;
  double phi_prev = 0.0;
  for (int p = 0; p < parts && acc.t >= kOpaque; ++p) {
    const double v0 = static_cast<double>(p) / parts, v1 = static_cast<double>(p + 1) / parts;
    const double phi_end = p + 1 == parts ? c.phi1 : cellPhi(c, v1, reference);
    const double t = std::exp(-l * (phi_end - phi_prev));
    double j = 0.0;
    for (int q = 0; q < kQ8; ++q) {
      const double x = q < 4 ? 0.5 - 0.5 * kX8[q] : 0.5 + 0.5 * kX8[q - 4];
      const double v = v0 + (v1 - v0) * x;
      j += 0.5 * kW8[q % 4] * std::exp(-l * (cellPhi(c, v, reference) - phi_prev));
    }
    const glm::dvec3 cs = c.c0 + (c.c1 - c.c0) * v0, ce = c.c0 + (c.c1 - c.c0) * v1;
    const glm::dvec3 col = cs - ce * t + (ce - cs) * j;
    acc = over(acc, {col.r, col.g, col.b, t});
    phi_prev = phi_end;
  }
  acc.t = std::exp(-z);
  return acc;
}

Piece cellPiece(const Cell& c, double l, double reference) {
  const double z = l * c.phi1;
  const double t = std::exp(-z);
  const double opacity = 1.0 - t;  // absolute accuracy is what the table needs
  if (c.constant_colour) return {c.c0.r * opacity, c.c0.g * opacity, c.c0.b * opacity, t};
  double j;
  if (c.constant_alpha) {
    j = z > 1e-9 ? opacity / z : 1.0 - 0.5 * z;  // exp(-z v) integrates in closed form
  } else if (z <= kZmax) {
    j = 0.0;
    for (int q = 0; q < kQ; ++q) j += kWeight[q] * std::exp(-l * c.phi[q]);
  } else {
    return thickCell(c, l, z, reference);
  }
  const glm::dvec3 col = c.c0 - c.c1 * t + (c.c1 - c.c0) * j;
  return {col.r, col.g, col.b, t};
}

// Both directions of a one-cell bin at once. The backward cell's nodes are the forward ones
// mirrored, so its exponentials are T / E (E >= exp(-kZmax) here, so the division is harmless).
bool thinPair(const Cell& c, double l, Piece& fwd, Piece& bwd) {
  const double z = l * c.phi1;
  if (z > kZmax || c.constant_colour || c.constant_alpha) return false;
  const double t = std::exp(-z);
  double jf = 0.0, jb = 0.0;
  for (int q = 0; q < kQ; ++q) {
    const double e = std::exp(-l * c.phi[q]);
    jf += kWeight[q] * e;
    jb += kWeight[q] / e;  // the nodes and weights are symmetric
  }
  jb *= t;
  const glm::dvec3 cf = c.c0 - c.c1 * t + (c.c1 - c.c0) * jf;
  const glm::dvec3 cb = c.c1 - c.c0 * t + (c.c0 - c.c1) * jb;
  fwd = {cf.r, cf.g, cf.b, t};
  bwd = {cb.r, cb.g, cb.b, t};
  return true;
}

Piece binPiece(const Bin& bin, double l, double reference) {
  Piece p;
  if (bin.clear) return p;
  for (const Cell& c : bin.cells) {
    if (c.phi1 == 0.0) continue;  // no extinction: no emission either
    p = over(p, cellPiece(c, l, reference));
    if (p.t < kOpaque) break;
  }
  return p;
}

struct Item {
  int slice = 0;
  int d = 0;
  int src = -1;  // slice to composite from, or -1: from pieces
  int p = 1;     // entries of `src` per entry
};

int smallestPrimeFactor(int g) {
  for (int p = 2; p * p <= g; ++p)
    if (g % p == 0) return p;
  return g;
}

class FastBuilder {
 public:
  FastBuilder(const TransferFunction& tf, const PreintSlices& slices, PreintTable& table)
      : tf_(tf), ptf_(tf), slices_(slices), table_(table) {
    const int bins = table.n() - 1;
    up_.resize(static_cast<std::size_t>(bins));
    down_.resize(static_cast<std::size_t>(bins));
    for (int k = 0; k < bins; ++k) {
      up_[static_cast<std::size_t>(k)] = makeBin(ptf_, table.node(k), table.node(k + 1), false);
      down_[static_cast<std::size_t>(k)] = makeBin(ptf_, table.node(k), table.node(k + 1), true);
    }
  }

  void run(int threads) {
    for (const auto& level : plan()) {
      std::atomic<std::size_t> next{0};
      auto work = [&] {
        Scratch s;
        for (std::size_t i = next++; i < level.size(); i = next++) execute(level[i], s);
      };
      std::vector<std::thread> pool;
      const int extra = std::min<int>(threads - 1, static_cast<int>(level.size()) - 1);
      for (int t = 0; t < extra; ++t) pool.emplace_back(work);
      work();
      for (auto& t : pool) t.join();
    }
  }

 private:
  struct Scratch {
    std::vector<Piece> fwd, bwd, up, down, blocks;
  };

  // Items grouped by dependency depth: level 0 needs nothing, level L reads level L-1 only.
  std::vector<std::vector<Item>> plan() const {
    const int n = table_.n();
    std::vector<std::vector<Item>> levels(1);
    std::vector<int> depth(static_cast<std::size_t>(table_.slices()) * n, 0);
    for (int j = 0; j < table_.slices(); ++j) {
      const int m = slices_.multiplier[static_cast<std::size_t>(j)];
      for (int d = 0; d < n; ++d) {
        Item item{j, d, -1, 1};
        const int g = d == 0 ? 1 : std::gcd(m, d);
        if (g > 1) {
          const int p = smallestPrimeFactor(g);
          const auto& mult = slices_.multiplier;
          const auto it = std::find(mult.begin(), mult.end(), m / p);
          if (it != mult.end()) item = {j, d, static_cast<int>(it - mult.begin()), p};
        }
        int lv = 0;
        if (item.src >= 0) lv = depth[static_cast<std::size_t>(item.src) * n + d / item.p] + 1;
        depth[static_cast<std::size_t>(j) * n + d] = lv;
        if (lv >= static_cast<int>(levels.size())) levels.resize(static_cast<std::size_t>(lv) + 1);
        levels[static_cast<std::size_t>(lv)].push_back(item);
      }
    }
    return levels;
  }

  void execute(const Item& item, Scratch& s) {
    const double h = slices_.h[static_cast<std::size_t>(item.slice)];
    if (item.d == 0) {
      for (int i = 0; i < table_.n(); ++i)
        storeEntry(table_, item.slice, i, i, homogeneous(tf_, table_.node(i), h));
    } else if (item.src < 0) {
      fromPieces(item, h / item.d, s);
    } else {
      composite(item, s);
    }
  }

  void fromPieces(const Item& item, double l, Scratch& s) {
    const std::size_t bins = up_.size();
    const double ref = ptf_.reference();
    s.fwd.resize(bins);
    s.bwd.resize(bins);
    for (std::size_t k = 0; k < bins; ++k) {
      const Bin& up = up_[k];
      Piece& f = s.fwd[k];
      Piece& b = s.bwd[bins - 1 - k];
      if (up.clear) {
        f = b = Piece{};
      } else if (up.cells.size() != 1 || !thinPair(up.cells[0], l, f, b)) {
        f = binPiece(up, l, ref);
        b = binPiece(down_[k], l, ref);
      }
    }
    blockWindow(s.fwd, item.d, s.up, s.blocks);
    blockWindow(s.bwd, item.d, s.down, s.blocks);
    storeDiagonal(table_, item.slice, item.d, s.up, s.down);
  }

  void composite(const Item& item, Scratch& s) {
    const int n = table_.n(), d = item.d, q = d / item.p;
    std::vector<Piece>& up_out = s.up;
    std::vector<Piece>& down_out = s.down;
    up_out.clear();
    down_out.clear();
    // Raw reads: this loop is the hot path of the 3D layouts (one load per source entry).
    const float* src = table_.data().data() + static_cast<std::size_t>(item.src) * n * n * 4;
    auto load = [&](int i_f, int i_b) {
      const float* e = src + (static_cast<std::size_t>(i_b) * n + i_f) * 4;
      return Piece{e[0], e[1], e[2], 1.0 - static_cast<double>(e[3])};
    };
    for (int f = 0; f + d < n; ++f) {
      Piece up, down;
      for (int t = 0; t < item.p; ++t) {
        up = over(up, load(f + t * q, f + (t + 1) * q));
        down = over(down, load(n - 1 - f - t * q, n - 1 - f - (t + 1) * q));
      }
      down_out.push_back(down);
      up_out.push_back(up);
    }
    storeDiagonal(table_, item.slice, d, up_out, down_out);
  }

  const TransferFunction& tf_;
  PiecewiseTf ptf_;
  const PreintSlices& slices_;
  PreintTable& table_;
  std::vector<Bin> up_, down_;  // down_[k]: bin k traversed from node k+1 to node k
};

}  // namespace

void buildFast(const TransferFunction& tf, const PreintSlices& slices, PreintTable& table,
               int threads) {
  FastBuilder builder(tf, slices, table);
  builder.run(threads);
}

}  // namespace volroam::preint
