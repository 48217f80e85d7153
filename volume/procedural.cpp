// Procedural generators (angio, head, Marschner-Lobb): every voxel is a pure function of
// (name, size, seed, x, y, z), so slabs can be generated in any order and chunking.
#include "volume/procedural.h"

#include <algorithm>
#include <charconv>
#include <cmath>
#include <limits>
#include <numbers>

#include <glm/geometric.hpp>

namespace volroam {
namespace {

constexpr double kPi = std::numbers::pi;
constexpr std::uint32_t kMaxSize = 4096;
// The angio and head phantoms span 256 mm whatever their size (0.5 mm voxels at 512^3).
constexpr double kPhantomExtentMm = 256.0;

// ---- Hash-based randomness: values depend on keys, never on the order of generation ----------

std::uint64_t mix64(std::uint64_t x) {  // splitmix64 finaliser
  x += 0x9e3779b97f4a7c15ull;
  x = (x ^ (x >> 30)) * 0xbf58476d1ce4e5b9ull;
  x = (x ^ (x >> 27)) * 0x94d049bb133111ebull;
  return x ^ (x >> 31);
}

std::uint64_t hashKey(std::uint64_t seed, std::uint64_t salt) { return mix64(seed ^ mix64(salt)); }

double uniform01(std::uint64_t h) { return double(h >> 11) * 0x1.0p-53; }

// Sum of four 16-bit uniforms (Irwin-Hall), scaled to zero mean and unit variance: close enough
// to Gaussian CT noise, from one hash.
double gaussianish(std::uint64_t h) {
  const double s = double(h & 0xffffu) + double((h >> 16) & 0xffffu) +
                   double((h >> 32) & 0xffffu) + double(h >> 48);
  return (s / 65535.0 - 2.0) * 1.7320508075688772;
}

// Per-voxel noise keyed on the linear voxel index.
class VoxelNoise {
 public:
  VoxelNoise(std::uint64_t seed, std::uint64_t salt) : key_(hashKey(seed, salt)) {}
  double at(std::uint64_t index) const { return gaussianish(mix64(key_ + index)); }

 private:
  std::uint64_t key_;
};

// A sequential generator for building the vessel tree up front; each branch gets its own
// stream keyed by its id, so a branch's shape does not depend on how many others exist.
class Rng {
 public:
  explicit Rng(std::uint64_t key) : state_(key) {}
  double uniform(double lo, double hi) { return lo + (hi - lo) * uniform01(next()); }
  glm::dvec3 unitVector() {
    const double z = uniform(-1.0, 1.0);
    const double phi = uniform(0.0, 2.0 * kPi);
    const double r = std::sqrt(1.0 - z * z);
    return {r * std::cos(phi), r * std::sin(phi), z};
  }

 private:
  std::uint64_t next() { return mix64(state_ += 0x632be59bd9b4e019ull); }
  std::uint64_t state_;
};

double smoothstep01(double t) { return t * t * (3.0 - 2.0 * t); }

// Smooth value noise in [-1, 1] on a lattice of `cells` cells across the volume (so its
// features are the same physical size at every resolution). Evaluated slice by slice: the
// lattice is interpolated once per slice and once per row, leaving one lerp per voxel.
class SmoothNoise {
 public:
  SmoothNoise(std::uint64_t seed, std::uint64_t salt, std::uint32_t size, std::uint32_t cells)
      : key_(hashKey(seed, salt)), size_(size), cells_(cells),
        plane_(std::size_t(cells + 1) * (cells + 1)), row_(cells + 1), xi_(size), xw_(size) {
    for (std::uint32_t x = 0; x < size; ++x) {
      const double u = latticeCoord(x);
      xi_[x] = std::min(std::uint32_t(u), cells - 1);
      xw_[x] = smoothstep01(u - xi_[x]);
    }
  }
  void beginSlice(std::uint32_t z) {
    const double w = latticeCoord(z);
    const std::uint32_t k = std::min(std::uint32_t(w), cells_ - 1);
    const double t = smoothstep01(w - k);
    for (std::uint32_t j = 0; j <= cells_; ++j)
      for (std::uint32_t i = 0; i <= cells_; ++i) {
        const double a = lattice(i, j, k), b = lattice(i, j, k + 1);
        plane_[std::size_t(j) * (cells_ + 1) + i] = a + (b - a) * t;
      }
  }
  void beginRow(std::uint32_t y) {
    const double v = latticeCoord(y);
    const std::uint32_t j = std::min(std::uint32_t(v), cells_ - 1);
    const double t = smoothstep01(v - j);
    for (std::uint32_t i = 0; i <= cells_; ++i) {
      const double a = plane_[std::size_t(j) * (cells_ + 1) + i];
      const double b = plane_[std::size_t(j + 1) * (cells_ + 1) + i];
      row_[i] = a + (b - a) * t;
    }
  }
  double at(std::uint32_t x) const {
    const double a = row_[xi_[x]], b = row_[xi_[x] + 1];
    return a + (b - a) * xw_[x];
  }

 private:
  double latticeCoord(std::uint32_t voxel) const { return (voxel + 0.5) / size_ * cells_; }
  double lattice(std::uint32_t i, std::uint32_t j, std::uint32_t k) const {
    const std::uint64_t cell = (std::uint64_t(k) << 42) ^ (std::uint64_t(j) << 21) ^ i;
    return 2.0 * uniform01(mix64(key_ ^ mix64(cell))) - 1.0;
  }

  std::uint64_t key_;
  std::uint32_t size_, cells_;
  std::vector<double> plane_, row_;
  std::vector<std::uint32_t> xi_;
  std::vector<double> xw_;
};

// ---- Common plumbing --------------------------------------------------------------------------

ValueMapping hounsfieldMapping() {
  ValueMapping m;
  m.offset = -1024.0;  // data range [-1024, 3071] HU in 12 bits, as CT scanners store it
  m.scale = 1.0;
  m.unit = "HU";
  return m;
}

Scalar quantizeHu(double hu) {
  return static_cast<Scalar>(std::clamp(hu, -1024.0, 3071.0) + 1024.5);
}

VolumeInfo makeInfo(const ProceduralSpec& spec, double spacing, ValueMapping mapping) {
  VolumeInfo info;
  info.dims = glm::u32vec3(spec.size);
  info.spacing = glm::dvec3(spacing);
  info.physical_from_index = glm::dmat4(1.0);
  for (int axis = 0; axis < 3; ++axis) info.physical_from_index[axis][axis] = spacing;
  info.mapping = std::move(mapping);
  info.description = "procedural " + spec.name + " " + std::to_string(spec.size) + "^3 seed " +
                     std::to_string(spec.seed);
  return info;
}

// Generates in chunks of a few million voxels, so a caller reading the whole volume at once
// never makes the generator hold more than a small slab of scratch data.
class ProceduralVolume : public VolumeSource {
 public:
  explicit ProceduralVolume(VolumeInfo info) : info_(std::move(info)) {}
  const VolumeInfo& info() const override { return info_; }
  Status readSlices(std::uint32_t z0, std::uint32_t count, Scalar* out) override {
    VR_CHECK(std::uint64_t(z0) + count <= info_.dims.z, "readSlices beyond the volume");
    const std::size_t slice = std::size_t(info_.dims.x) * info_.dims.y;
    const std::uint32_t chunk = std::max<std::uint32_t>(1, std::uint32_t((1u << 22) / slice));
    for (std::uint32_t z = z0; z < z0 + count; z += chunk) {
      const std::uint32_t n = std::min(chunk, z0 + count - z);
      generate(z, n, out + slice * (z - z0));
    }
    return Ok{};
  }

 protected:
  // Fills slices [z0, z0 + count) into out.
  virtual void generate(std::uint32_t z0, std::uint32_t count, Scalar* out) = 0;
  std::uint32_t size() const { return info_.dims.x; }

 private:
  VolumeInfo info_;
};

// ---- Marschner-Lobb ---------------------------------------------------------------------------

constexpr double kMlFm = 6.0;
constexpr double kMlAlpha = 0.25;

double mlRadial(double x, double y) {
  const double r = std::sqrt(x * x + y * y);
  return kMlAlpha * (1.0 + std::cos(2.0 * kPi * kMlFm * std::cos(kPi * r / 2.0)));
}

double mlAxial(double z) { return 1.0 - std::sin(kPi * z / 2.0); }

// [0, 1] over the full internal range. (ValueMapping::forRange(0, 1) would keep unit steps, as it
// does for integer data, and quantise the signal to two values.)
ValueMapping unitIntervalMapping() {
  ValueMapping m;
  m.offset = 0.0;
  m.scale = 1.0 / kInternalMax;
  return m;
}

class MarschnerLobbVolume final : public ProceduralVolume {
 public:
  explicit MarschnerLobbVolume(const ProceduralSpec& spec)
      : ProceduralVolume(makeInfo(spec, 1.0, unitIntervalMapping())) {}

 protected:
  void generate(std::uint32_t z0, std::uint32_t count, Scalar* out) override {
    const std::uint32_t n = size();
    buildRadialTable();
    const ValueMapping& mapping = info().mapping;
    for (std::uint32_t k = 0; k < count; ++k) {
      const double axial = mlAxial(centre(z0 + k));
      Scalar* slice = out + std::size_t(k) * n * n;
      for (std::size_t i = 0; i < radial_.size(); ++i)
        slice[i] = mapping.quantize((axial + radial_[i]) / (2.0 * (1.0 + kMlAlpha)));
    }
  }

 private:
  double centre(std::uint32_t i) const { return -1.0 + (i + 0.5) * 2.0 / size(); }
  // The radial term does not depend on z: one slice-sized table serves every slice.
  void buildRadialTable() {
    if (!radial_.empty()) return;
    const std::uint32_t n = size();
    radial_.resize(std::size_t(n) * n);
    for (std::uint32_t y = 0; y < n; ++y)
      for (std::uint32_t x = 0; x < n; ++x)
        radial_[std::size_t(y) * n + x] = mlRadial(centre(x), centre(y));
  }
  std::vector<double> radial_;
};

// ---- Angiography phantom ----------------------------------------------------------------------

constexpr double kTissueHu = 40.0;

// A capsule with linearly varying radius, in voxel coordinates. Vessel segments and (zero-length)
// calcified spots are both capsules; `contrast` is the HU above tissue at full coverage.
struct Capsule {
  glm::dvec3 a{0.0}, ab{0.0};
  double ra = 0.0, rb = 0.0, inv_len2 = 0.0, contrast = 0.0;
  std::uint32_t zlo = 0, zhi = 0;  // slices it can touch, inclusive
  double reach() const { return std::max(ra, rb) + 0.5; }
};

// Body cross-section in normalised [0,1] coordinates: an ellipse around the volume axis.
constexpr double kBodyAx = 0.44, kBodyAy = 0.34;

double bodyNorm(double x, double y) {
  const double dx = (x - 0.5) / kBodyAx, dy = (y - 0.5) / kBodyAy;
  return std::sqrt(dx * dx + dy * dy);
}

// Builds the vessel tree from the seed in normalised coordinates, converted to voxels on output.
// Each branch's random stream is keyed by its id (a hash of its parent's id and its place), so
// the coarse tree is the same at every size and finer sizes (up to 1024) only add thinner
// generations.
class VesselTreeBuilder {
 public:
  VesselTreeBuilder(std::uint64_t seed, std::uint32_t size) : seed_(seed), n_(size) {}

  std::vector<Capsule> build() {
    // An aorta-like trunk down the volume that bifurcates near the bottom.
    branch({0.5, 0.56, -0.02}, {0.0, 0.0, 1.0}, 0.05, 0.74, 370.0, 1, 0);
    return std::move(capsules_);
  }

 private:
  static constexpr double kMinRadiusVoxels = 0.9;
  // Above 1024^3 the tree stops refining (at 0.22 mm radius): each finer generation multiplies
  // the capsule count, and at 4096^3 a one-voxel floor would take 1.4 GB and 15 s to build.
  static constexpr double kFinestRadius = kMinRadiusVoxels / 1024.0;
  static constexpr double kSideBranchChance = 0.3;  // per segment
  static constexpr int kMaxDepth = 24;

  struct Child {
    double angle, radius_ratio, length_ratio, contrast_delta;
  };

  static std::uint64_t childId(std::uint64_t id, std::uint64_t k) { return mix64(id * 8 + k); }

  // A curved branch of short capsules (a slightly perturbed walk), with side branches along the
  // way and a bifurcation at its end.
  void branch(glm::dvec3 p, glm::dvec3 dir, double radius, double length, double contrast,
              std::uint64_t id, int depth) {
    Rng rng(hashKey(seed_, id));
    const int steps = std::clamp(int(std::ceil(length / (radius * 2.0))), 3, 10);
    const double step = length / steps;
    const double taper = std::pow(0.85, 1.0 / steps);
    for (int s = 0; s < steps; ++s) {
      dir = steer(p, glm::normalize(dir + 0.22 * rng.unitVector()), radius);
      const glm::dvec3 q = p + dir * step;
      addCapsule(p, q, radius, radius * taper, contrast);
      maybeCalcify(rng, p, q, dir, radius);
      // Draw every random number before deciding what to keep: the stream must not depend on size.
      const double chance = rng.uniform(0.0, 1.0);
      const glm::dvec3 axis = perpendicular(dir, rng.unitVector());
      const Child side{rng.uniform(0.8, 1.4), rng.uniform(0.3, 0.6), rng.uniform(0.35, 0.6),
                       rng.uniform(-25.0, 25.0)};
      if (s > 0 && chance < kSideBranchChance && depth < kMaxDepth)
        spawn(side, q, dir, axis, radius, length, contrast, childId(id, 2 + std::uint64_t(s)),
              depth);
      p = q;
      radius *= taper;
    }
    const glm::dvec3 axis = perpendicular(dir, rng.unitVector());
    const Child major{rng.uniform(0.3, 0.6), rng.uniform(0.76, 0.84), rng.uniform(0.72, 0.9),
                      rng.uniform(-25.0, 25.0)};
    const Child minor{-rng.uniform(0.45, 0.9), rng.uniform(0.6, 0.8), rng.uniform(0.6, 0.85),
                      rng.uniform(-25.0, 25.0)};
    if (depth >= kMaxDepth) return;
    spawn(major, p, dir, axis, radius, length, contrast, childId(id, 0), depth);
    spawn(minor, p, dir, axis, radius, length, contrast, childId(id, 1), depth);
  }

  // Radii shrink per generation; a child thinner than about a voxel at this size is not drawn.
  void spawn(const Child& c, glm::dvec3 p, glm::dvec3 dir, glm::dvec3 axis, double radius,
             double length, double contrast, std::uint64_t id, int depth) {
    const double r = radius * c.radius_ratio;
    if (r * n_ < kMinRadiusVoxels || r < kFinestRadius) return;
    branch(p, rotate(dir, axis, c.angle), r, length * c.length_ratio,
           std::clamp(contrast + c.contrast_delta, 260.0, 410.0), id, depth + 1);
  }

  // Calcified plaque sits in the wall of the larger vessels.
  void maybeCalcify(Rng& rng, glm::dvec3 p, glm::dvec3 q, glm::dvec3 dir, double radius) {
    const double chance = rng.uniform(0.0, 1.0);
    const glm::dvec3 side = perpendicular(dir, rng.unitVector());
    const double spot = radius * rng.uniform(0.25, 0.45);
    const double hu = rng.uniform(950.0, 1250.0);
    if (chance > 0.1 || radius * n_ < 2.5) return;
    const glm::dvec3 centre = 0.5 * (p + q) + side * (radius * 0.8);
    addCapsule(centre, centre, spot, spot, hu - kTissueHu);
  }

  // Keeps vessels inside the body ellipse (they may leave through the top and bottom faces, as in
  // a real scan): bend back towards the axis near the skin.
  static glm::dvec3 steer(glm::dvec3 p, glm::dvec3 dir, double radius) {
    const double q = bodyNorm(p.x, p.y) + radius / kBodyAy;  // the wall, not the axis
    if (q > 0.7) {
      const glm::dvec3 inward{-(p.x - 0.5) / (kBodyAx * kBodyAx),
                              -(p.y - 0.5) / (kBodyAy * kBodyAy), 0.0};
      dir += glm::normalize(inward) * (3.0 * (q - 0.7));
    }
    return glm::normalize(dir);
  }

  static glm::dvec3 perpendicular(glm::dvec3 dir, glm::dvec3 random) {
    glm::dvec3 v = glm::cross(dir, random);
    if (glm::dot(v, v) < 1e-12) v = glm::cross(dir, glm::dvec3(1.0, 0.0, 0.0));
    if (glm::dot(v, v) < 1e-12) v = glm::cross(dir, glm::dvec3(0.0, 1.0, 0.0));
    return glm::normalize(v);
  }

  // Rodrigues' rotation of v about the unit axis k (k perpendicular to v here).
  static glm::dvec3 rotate(glm::dvec3 v, glm::dvec3 k, double angle) {
    return v * std::cos(angle) + glm::cross(k, v) * std::sin(angle) +
           k * (glm::dot(k, v) * (1.0 - std::cos(angle)));
  }

  void addCapsule(glm::dvec3 p, glm::dvec3 q, double r0, double r1, double contrast) {
    Capsule c;
    const double n = n_;
    c.a = p * n - 0.5;  // voxel i has its centre at normalised (i + 0.5) / n
    c.ab = (q - p) * n;
    c.ra = r0 * n;
    c.rb = r1 * n;
    const double len2 = glm::dot(c.ab, c.ab);
    c.inv_len2 = len2 > 1e-12 ? 1.0 / len2 : 0.0;
    c.contrast = contrast;
    const double lo = std::min(c.a.z, c.a.z + c.ab.z) - c.reach();
    const double hi = std::max(c.a.z, c.a.z + c.ab.z) + c.reach();
    if (hi < 0.0 || lo > n - 1.0) return;
    c.zlo = std::uint32_t(std::max(0.0, std::floor(lo)));
    c.zhi = std::uint32_t(std::min(n - 1.0, std::ceil(hi)));
    capsules_.push_back(c);
  }

  std::uint64_t seed_;
  std::uint32_t n_;
  std::vector<Capsule> capsules_;
};

class AngioVolume final : public ProceduralVolume {
 public:
  explicit AngioVolume(const ProceduralSpec& spec)
      : ProceduralVolume(makeInfo(spec, kPhantomExtentMm / spec.size, hounsfieldMapping())),
        seed_(spec.seed), capsules_(VesselTreeBuilder(spec.seed, spec.size).build()),
        stamp_(capsules_.size(), 0), body_dx2_(spec.size) {
    for (std::uint32_t x = 0; x < spec.size; ++x) {
      const double dx = ((x + 0.5) / spec.size - 0.5) / kBodyAx;
      body_dx2_[x] = dx * dx;
    }
    binCapsules();
  }

 protected:
  void generate(std::uint32_t z0, std::uint32_t count, Scalar* out) override {
    const std::uint32_t n = size();
    vessel_.assign(std::size_t(n) * n * count, 0.0f);
    ++chunk_;
    for (std::uint32_t b = z0 / kBinSlices; b <= (z0 + count - 1) / kBinSlices; ++b)
      for (std::uint32_t i : bins_[b]) {
        if (stamp_[i] == chunk_) continue;  // already drawn into this chunk from another bin
        stamp_[i] = chunk_;
        rasterize(capsules_[i], z0, count);
      }
    SmoothNoise tissue(seed_, 11, n, 5), fat(seed_, 12, n, 7);
    const VoxelNoise noise(seed_, 13);
    for (std::uint32_t k = 0; k < count; ++k)
      composeSlice(z0 + k, vessel_.data() + std::size_t(k) * n * n, tissue, fat, noise,
                   out + std::size_t(k) * n * n);
  }

 private:
  static constexpr std::uint32_t kBinSlices = 8;

  // Coarse binning by z: a chunk visits only the capsules listed in the bins it overlaps, so the
  // cost is the voxels near vessels, not voxels times segments.
  void binCapsules() {
    bins_.resize(size() / kBinSlices + 1);
    for (std::uint32_t i = 0; i < capsules_.size(); ++i)
      for (std::uint32_t b = capsules_[i].zlo / kBinSlices; b <= capsules_[i].zhi / kBinSlices; ++b)
        bins_[b].push_back(i);
  }

  // Max-combines the capsule's partial-volume contrast into the chunk's vessel buffer, visiting
  // only the bounding box of the part of the capsule near each slice.
  void rasterize(const Capsule& c, std::uint32_t z0, std::uint32_t count) {
    const std::uint32_t n = size();
    const double reach = c.reach();
    const std::uint32_t zb = std::max(z0, c.zlo), ze = std::min(z0 + count - 1, c.zhi);
    for (std::uint32_t z = zb; z <= ze; ++z) {
      double t0 = 0.0, t1 = 1.0;
      if (std::abs(c.ab.z) > 1e-9) {
        t0 = (z - reach - c.a.z) / c.ab.z;
        t1 = (z + reach - c.a.z) / c.ab.z;
        if (t0 > t1) std::swap(t0, t1);
        t0 = std::max(t0, 0.0);
        t1 = std::min(t1, 1.0);
        if (t0 > t1) continue;
      }
      const glm::dvec3 p0 = c.a + c.ab * t0, p1 = c.a + c.ab * t1;
      const int xlo = std::max(0, int(std::floor(std::min(p0.x, p1.x) - reach)));
      const int xhi = std::min(int(n) - 1, int(std::ceil(std::max(p0.x, p1.x) + reach)));
      const int ylo = std::max(0, int(std::floor(std::min(p0.y, p1.y) - reach)));
      const int yhi = std::min(int(n) - 1, int(std::ceil(std::max(p0.y, p1.y) + reach)));
      float* slice = vessel_.data() + std::size_t(z - z0) * n * n;
      for (int y = ylo; y <= yhi; ++y)
        for (int x = xlo; x <= xhi; ++x)
          drawVoxel(c, glm::dvec3(x, y, z), slice[std::size_t(y) * n + std::size_t(x)]);
    }
  }

  // Partial volume: coverage falls linearly over one voxel across the vessel wall.
  static void drawVoxel(const Capsule& c, glm::dvec3 p, float& value) {
    const glm::dvec3 w = p - c.a;
    const double t = std::clamp(glm::dot(w, c.ab) * c.inv_len2, 0.0, 1.0);
    const glm::dvec3 d = w - c.ab * t;
    const double edge = c.ra + (c.rb - c.ra) * t + 0.5;
    const double d2 = glm::dot(d, d);
    if (d2 >= edge * edge) return;
    const float v = float(std::min(1.0, edge - std::sqrt(d2)) * c.contrast);
    value = std::max(value, v);
  }

  void composeSlice(std::uint32_t z, const float* vessel, SmoothNoise& tissue, SmoothNoise& fat,
                    const VoxelNoise& noise, Scalar* out) const {
    const std::uint32_t n = size();
    const Layers layers{kPhantomExtentMm / n};
    tissue.beginSlice(z);
    fat.beginSlice(z);
    for (std::uint32_t y = 0; y < n; ++y) {
      tissue.beginRow(y);
      fat.beginRow(y);
      const double dy = ((y + 0.5) / n - 0.5) / kBodyAy;
      const std::uint64_t row = (std::uint64_t(z) * n + y) * n;
      for (std::uint32_t x = 0; x < n; ++x) {
        // Depth below the skin in mm, measured along the minor axis (good enough for layers).
        const double depth_mm =
            (1.0 - std::sqrt(body_dx2_[x] + dy * dy)) * kBodyAy * kPhantomExtentMm;
        double hu = -1000.0;  // outside the body: half of all voxels, so keep it cheap
        if (depth_mm > -layers.voxel_mm) {
          const double soft = kTissueHu + 12.0 * tissue.at(x);
          const double contrast = double(vessel[std::size_t(y) * n + x]);
          hu = depth_mm > layers.deepest_mm ? soft + contrast
                                            : layers.hu(depth_mm, soft, contrast, fat.at(x));
        }
        out[std::size_t(y) * n + x] = quantizeHu(hu + 12.0 * noise.at(row + x));
      }
    }
  }

  // Air, a skin edge, a subcutaneous fat layer of varying thickness, then soft tissue (with the
  // vessels in it), each boundary a one-voxel partial-volume ramp.
  struct Layers {
    static constexpr double kSkinMm = 2.0, kFatMm = 9.0, kFatVariationMm = 5.0;
    explicit Layers(double voxel) : voxel_mm(voxel), inv_voxel_mm(1.0 / voxel) {}
    double voxel_mm, inv_voxel_mm;
    double deepest_mm = kSkinMm + kFatMm + kFatVariationMm + 3.0 + voxel_mm;  // all below: flesh
    double ramp(double signed_mm) const {
      return std::clamp(signed_mm * inv_voxel_mm + 0.5, 0.0, 1.0);
    }
    double hu(double depth_mm, double soft, double contrast, double fat_noise) const {
      const double fat_mm = kFatMm + kFatVariationMm * fat_noise;
      const double in_fat = ramp(depth_mm - kSkinMm) * (1.0 - ramp(depth_mm - kSkinMm - fat_mm));
      // Vessels stop under the skin even where a thick one was steered back too late.
      const double flesh = soft + (-95.0 - soft) * in_fat + contrast * ramp(depth_mm - 3.0);
      return -1000.0 + (flesh + 1000.0) * ramp(depth_mm);
    }
  };

  std::uint64_t seed_;
  std::vector<Capsule> capsules_;
  std::vector<std::vector<std::uint32_t>> bins_;  // capsule ids per kBinSlices slices
  std::vector<std::uint32_t> stamp_;              // last chunk each capsule was drawn into
  std::uint32_t chunk_ = 0;
  std::vector<double> body_dx2_;                  // x term of bodyNorm() squared, per column
  std::vector<float> vessel_;                     // contrast above tissue, per voxel of a chunk
};

// ---- Head phantom -----------------------------------------------------------------------------

// Shepp-Logan-like: ellipsoids in [-1,1]^3 (x left-right, y back-to-front, z up), painted in
// order, each replacing what lies under it. Bone takes its density from a smooth noise field.
struct Ellipsoid {
  glm::dvec3 centre, axes;
  double angle_z;  // rotation about z, radians
  double hu;       // NaN: bone, density from the noise field
};

const std::vector<Ellipsoid>& headEllipsoids() {
  constexpr double kBone = std::numeric_limits<double>::quiet_NaN();
  static const std::vector<Ellipsoid> list = {
      {{0.0, 0.0, -0.02}, {0.74, 0.92, 0.90}, 0.0, 40.0},     // skin and scalp
      {{0.0, 0.0, -0.01}, {0.72, 0.90, 0.87}, 0.0, -90.0},    // subcutaneous fat
      {{0.0, 0.0, 0.0}, {0.69, 0.87, 0.84}, 0.0, kBone},      // skull (outer table)
      {{0.0, 0.79, 0.30}, {0.13, 0.025, 0.07}, 0.0, -1000.0}, // frontal sinus, in the bone
      {{-0.2, 0.62, -0.5}, {0.11, 0.12, 0.12}, 0.0, -1000.0}, // maxillary sinuses
      {{0.2, 0.62, -0.5}, {0.11, 0.12, 0.12}, 0.0, -1000.0},
      {{0.0, 0.70, -0.45}, {0.05, 0.12, 0.15}, 0.0, -1000.0}, // nasal cavity
      {{-0.28, 0.80, -0.30}, {0.10, 0.10, 0.10}, 0.0, 12.0},  // eyes
      {{0.28, 0.80, -0.30}, {0.10, 0.10, 0.10}, 0.0, 12.0},
      // Inner table shifted up and forward: the skull is thicker at the base and the back.
      {{0.0, 0.015, 0.04}, {0.63, 0.80, 0.76}, 0.0, 38.0},    // brain, grey matter
      {{-0.25, 0.0, 0.08}, {0.26, 0.58, 0.50}, 0.0, 28.0},    // white matter, hemispheres
      {{0.25, 0.0, 0.08}, {0.26, 0.58, 0.50}, 0.0, 28.0},
      {{-0.09, 0.02, 0.10}, {0.05, 0.28, 0.12}, 0.2, 5.0},    // lateral ventricles (CSF)
      {{0.09, 0.02, 0.10}, {0.05, 0.28, 0.12}, -0.2, 5.0},
      {{0.0, -0.02, 0.02}, {0.015, 0.12, 0.06}, 0.0, 5.0},    // third ventricle
  };
  return list;
}

class HeadVolume final : public ProceduralVolume {
 public:
  explicit HeadVolume(const ProceduralSpec& spec)
      : ProceduralVolume(makeInfo(spec, kPhantomExtentMm / spec.size, hounsfieldMapping())),
        seed_(spec.seed), row_(spec.size) {}

 protected:
  void generate(std::uint32_t z0, std::uint32_t count, Scalar* out) override {
    const std::uint32_t n = size();
    SmoothNoise bone(seed_, 21, n, 9);
    const VoxelNoise noise(seed_, 22);
    for (std::uint32_t k = 0; k < count; ++k) {
      const std::uint32_t z = z0 + k;
      bone.beginSlice(z);
      for (std::uint32_t y = 0; y < n; ++y) {
        bone.beginRow(y);
        paintRow(y, z, bone);
        const std::uint64_t index = (std::uint64_t(z) * n + y) * n;
        Scalar* line = out + (std::size_t(k) * n + y) * n;
        for (std::uint32_t x = 0; x < n; ++x)
          line[x] = quantizeHu(row_[x] + 5.0 * noise.at(index + x));
      }
    }
  }

 private:
  double centre(std::uint32_t i) const { return -1.0 + (i + 0.5) * 2.0 / size(); }

  void paintRow(std::uint32_t y, std::uint32_t z, const SmoothNoise& bone) {
    std::fill(row_.begin(), row_.end(), -1000.0);
    for (const Ellipsoid& e : headEllipsoids()) paintEllipsoid(e, centre(y), centre(z), bone);
  }

  // The row meets an ellipsoid in one x interval (a quadratic in x); voxels at its ends get
  // their covered fraction, a partial-volume edge along x.
  void paintEllipsoid(const Ellipsoid& e, double y, double z, const SmoothNoise& bone) {
    const double c = std::cos(e.angle_z), s = std::sin(e.angle_z);
    // Local coordinates: u + x v, with the rotation undone and the axes scaled to 1.
    const double dy = y - e.centre.y;
    const glm::dvec3 u{(-e.centre.x * c + dy * s) / e.axes.x, (e.centre.x * s + dy * c) / e.axes.y,
                       (z - e.centre.z) / e.axes.z};
    const glm::dvec3 v{c / e.axes.x, -s / e.axes.y, 0.0};
    const double qa = glm::dot(v, v), qb = 2.0 * glm::dot(u, v), qc = glm::dot(u, u) - 1.0;
    const double disc = qb * qb - 4.0 * qa * qc;
    if (disc <= 0.0) return;
    const double root = std::sqrt(disc);
    const double n = size();
    // Normalised x -> continuous voxel index (voxel i spans [i - 0.5, i + 0.5]).
    const double i0 = ((-qb - root) / (2.0 * qa) + 1.0) * n / 2.0 - 0.5;
    const double i1 = ((-qb + root) / (2.0 * qa) + 1.0) * n / 2.0 - 0.5;
    const int first = std::max(0, int(std::floor(i0 + 0.5)));
    const int last = std::min(int(n) - 1, int(std::ceil(i1 - 0.5)));
    for (int i = first; i <= last; ++i) {
      const double cover = std::clamp(std::min(i + 0.5, i1) - std::max(i - 0.5, i0), 0.0, 1.0);
      const double hu = std::isnan(e.hu) ? boneHu(bone.at(std::uint32_t(i))) : e.hu;
      row_[std::size_t(i)] += (hu - row_[std::size_t(i)]) * cover;
    }
  }

  static double boneHu(double noise) { return std::clamp(1100.0 + 500.0 * noise, 700.0, 1500.0); }

  std::uint64_t seed_;
  std::vector<double> row_;
};

// ---- Spec parsing -----------------------------------------------------------------------------

std::string nameList() {
  std::string list;
  for (const std::string& name : proceduralNames()) list += (list.empty() ? "" : ", ") + name;
  return list;
}

std::optional<std::uint64_t> parseUnsigned(const std::string& text) {
  std::uint64_t value = 0;
  const char* end = text.data() + text.size();
  const auto [ptr, ec] = std::from_chars(text.data(), end, value);
  if (text.empty() || ec != std::errc() || ptr != end) return std::nullopt;
  return value;
}

std::vector<std::string> splitColons(const std::string& input) {
  std::vector<std::string> parts(1);
  for (char ch : input) {
    if (ch == ':') parts.emplace_back();
    else parts.back() += ch;
  }
  return parts;
}

}  // namespace

double marschnerLobb(double x, double y, double z) {
  return (mlAxial(z) + mlRadial(x, y)) / (2.0 * (1.0 + kMlAlpha));
}

std::vector<std::string> proceduralNames() { return {"angio", "head", "marschner-lobb"}; }

bool isProceduralSpec(const std::string& input) {
  const std::string name = input.substr(0, input.find(':'));
  const std::vector<std::string> names = proceduralNames();
  return std::find(names.begin(), names.end(), name) != names.end();
}

Expected<ProceduralSpec> parseProceduralSpec(const std::string& input) {
  const std::vector<std::string> parts = splitColons(input);
  if (!isProceduralSpec(input) || parts.size() > 3)
    return makeError(input + ": expected NAME[:SIZE[:SEED]] with NAME one of " + nameList());
  ProceduralSpec spec;
  spec.name = parts[0];
  if (parts.size() > 1) {
    const std::optional<std::uint64_t> size = parseUnsigned(parts[1]);
    if (!size || *size < 1 || *size > kMaxSize)
      return makeError(input + ": size must be an integer in 1.." + std::to_string(kMaxSize));
    spec.size = std::uint32_t(*size);
  }
  if (parts.size() > 2) {
    const std::optional<std::uint64_t> seed = parseUnsigned(parts[2]);
    if (!seed) return makeError(input + ": seed must be an integer in 0..2^64-1");
    spec.seed = *seed;
  }
  return spec;
}

Expected<std::unique_ptr<VolumeSource>> makeProcedural(const ProceduralSpec& spec) {
  if (spec.size < 1 || spec.size > kMaxSize)
    return makeError("procedural " + spec.name + ": size " + std::to_string(spec.size) +
                     " is outside 1.." + std::to_string(kMaxSize));
  std::unique_ptr<VolumeSource> source;
  if (spec.name == "angio") source = std::make_unique<AngioVolume>(spec);
  else if (spec.name == "head") source = std::make_unique<HeadVolume>(spec);
  else if (spec.name == "marschner-lobb") source = std::make_unique<MarschnerLobbVolume>(spec);
  else return makeError(spec.name + ": unknown generator; expected one of " + nameList());
  return source;
}

}  // namespace volroam
