// Procedural generators: spec parsing, determinism, slab independence, value ranges in data
// units, and the Marschner-Lobb generator against its analytic formula.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <functional>

#include "volume/procedural.h"

namespace volroam {
namespace {

std::unique_ptr<VolumeSource> make(const std::string& text) {
  Expected<ProceduralSpec> spec = parseProceduralSpec(text);
  EXPECT_TRUE(spec.ok()) << text;
  Expected<std::unique_ptr<VolumeSource>> source = makeProcedural(spec.value());
  EXPECT_TRUE(source.ok()) << text;
  return std::move(source).value();
}

// Reads the whole volume `chunk` slices at a time, first chunk first or last chunk first.
std::vector<Scalar> readChunked(VolumeSource& source, std::uint32_t chunk, bool reverse = false) {
  const glm::u32vec3 dims = source.info().dims;
  const std::size_t slice = std::size_t(dims.x) * dims.y;
  std::vector<Scalar> all(slice * dims.z);
  std::vector<std::uint32_t> starts;
  for (std::uint32_t z = 0; z < dims.z; z += chunk) starts.push_back(z);
  if (reverse) std::reverse(starts.begin(), starts.end());
  for (std::uint32_t z : starts) {
    const std::uint32_t count = std::min(chunk, dims.z - z);
    EXPECT_TRUE(source.readSlices(z, count, all.data() + slice * z).ok());
  }
  return all;
}

std::vector<Scalar> readWhole(const std::string& text) {
  std::unique_ptr<VolumeSource> source = make(text);
  return readChunked(*source, source->info().dims.z);
}

// Fraction of voxels whose data value lies in [lo, hi).
double fraction(const VolumeSource& source, const std::vector<Scalar>& voxels, double lo,
                double hi) {
  const ValueMapping& m = source.info().mapping;
  const auto in = [&](Scalar s) { return m.toData(s) >= lo && m.toData(s) < hi; };
  return double(std::count_if(voxels.begin(), voxels.end(), in)) / double(voxels.size());
}

// Mean data value of the 3x3x3 block around the voxel nearest normalised [-1,1]^3 point p.
double blockMean(const VolumeSource& source, const std::vector<Scalar>& voxels, glm::dvec3 p) {
  const std::uint32_t n = source.info().dims.x;
  // The 3x3x3 block must stay inside the volume (p = 0.99 would reach past the last slice).
  const glm::ivec3 c = glm::clamp(glm::ivec3((p + 1.0) * (n / 2.0)), glm::ivec3(1), glm::ivec3(int(n) - 2));
  double sum = 0.0;
  for (int dz = -1; dz <= 1; ++dz)
    for (int dy = -1; dy <= 1; ++dy)
      for (int dx = -1; dx <= 1; ++dx) {
        const std::size_t i = (std::size_t(c.z + dz) * n + std::size_t(c.y + dy)) * n +
                              std::size_t(c.x + dx);
        sum += source.info().mapping.toData(voxels[i]);
      }
  return sum / 27.0;
}

TEST(ProceduralSpec, RecognisesGeneratorNames) {
  EXPECT_TRUE(isProceduralSpec("angio"));
  EXPECT_TRUE(isProceduralSpec("head:512:7"));
  EXPECT_TRUE(isProceduralSpec("marschner-lobb:64"));
  EXPECT_TRUE(isProceduralSpec("angio:abc"));  // a generator, with a bad size: parse says why
  EXPECT_FALSE(isProceduralSpec("angiography.nrrd"));
  EXPECT_FALSE(isProceduralSpec("data/head.nii.gz"));
  EXPECT_FALSE(isProceduralSpec(""));
  EXPECT_EQ(proceduralNames(), (std::vector<std::string>{"angio", "head", "marschner-lobb"}));
}

TEST(ProceduralSpec, ParsesNameSizeAndSeed) {
  const ProceduralSpec plain = parseProceduralSpec("angio").value();
  EXPECT_EQ(plain.name, "angio");
  EXPECT_EQ(plain.size, 256u);
  EXPECT_EQ(plain.seed, 1u);
  const ProceduralSpec sized = parseProceduralSpec("angio:128").value();
  EXPECT_EQ(sized.size, 128u);
  EXPECT_EQ(sized.seed, 1u);
  const ProceduralSpec full = parseProceduralSpec("head:512:7").value();
  EXPECT_EQ(full.name, "head");
  EXPECT_EQ(full.size, 512u);
  EXPECT_EQ(full.seed, 7u);
  EXPECT_EQ(parseProceduralSpec("marschner-lobb:64").value().size, 64u);
  EXPECT_EQ(parseProceduralSpec("head:1").value().size, 1u);
  EXPECT_EQ(parseProceduralSpec("head:4096:18446744073709551615").value().seed,
            18446744073709551615ull);
}

TEST(ProceduralSpec, RejectsBadSpecsWithOneLine) {
  const auto message = [](const std::string& text) {
    Expected<ProceduralSpec> spec = parseProceduralSpec(text);
    EXPECT_FALSE(spec.ok()) << text;
    return spec.ok() ? std::string() : spec.error().message;
  };
  EXPECT_EQ(message("angio:abc"), "angio:abc: size must be an integer in 1..4096");
  EXPECT_EQ(message("angio:0"), "angio:0: size must be an integer in 1..4096");
  EXPECT_EQ(message("angio:4097"), "angio:4097: size must be an integer in 1..4096");
  EXPECT_EQ(message("angio:-5"), "angio:-5: size must be an integer in 1..4096");
  EXPECT_EQ(message("angio:"), "angio:: size must be an integer in 1..4096");
  EXPECT_EQ(message("angio:64x"), "angio:64x: size must be an integer in 1..4096");
  EXPECT_EQ(message("head:64:x"), "head:64:x: seed must be an integer in 0..2^64-1");
  EXPECT_EQ(message("head:64:-1"), "head:64:-1: seed must be an integer in 0..2^64-1");
  EXPECT_EQ(message("head:64:18446744073709551616"),
            "head:64:18446744073709551616: seed must be an integer in 0..2^64-1");
  EXPECT_EQ(message("head:64:1:2"),
            "head:64:1:2: expected NAME[:SIZE[:SEED]] with NAME one of angio, head, "
            "marschner-lobb");
  EXPECT_EQ(message("lungs:64"),
            "lungs:64: expected NAME[:SIZE[:SEED]] with NAME one of angio, head, marschner-lobb");
  for (const std::string text : {"angio:abc", "head:64:1:2", "lungs"})
    EXPECT_EQ(message(text).find('\n'), std::string::npos);
}

TEST(ProceduralSpec, MakeRejectsWhatParseWouldNot) {
  Expected<std::unique_ptr<VolumeSource>> unknown = makeProcedural({"lungs", 64, 1});
  ASSERT_FALSE(unknown.ok());
  EXPECT_EQ(unknown.error().message,
            "lungs: unknown generator; expected one of angio, head, marschner-lobb");
  EXPECT_FALSE(makeProcedural({"head", 0, 1}).ok());
  EXPECT_FALSE(makeProcedural({"head", 5000, 1}).ok());
}

TEST(Procedural, InfoDescribesTheVolume) {
  const std::unique_ptr<VolumeSource> angio = make("angio:128:3");
  const VolumeInfo& info = angio->info();
  EXPECT_EQ(info.dims, glm::u32vec3(128));
  EXPECT_DOUBLE_EQ(info.spacing.x, 2.0);  // 256 mm across at every size
  EXPECT_DOUBLE_EQ(info.physical_from_index[0][0], 2.0);
  EXPECT_DOUBLE_EQ(info.physical_from_index[2][2], 2.0);
  EXPECT_DOUBLE_EQ(info.physical_from_index[3][0], 0.0);
  EXPECT_EQ(info.description, "procedural angio 128^3 seed 3");
  EXPECT_DOUBLE_EQ(info.mapping.offset, -1024.0);
  EXPECT_DOUBLE_EQ(info.mapping.scale, 1.0);
  EXPECT_EQ(info.mapping.unit, "HU");
  EXPECT_DOUBLE_EQ(make("head:512")->info().spacing.z, 0.5);
  const std::unique_ptr<VolumeSource> ml = make("marschner-lobb:40");
  EXPECT_DOUBLE_EQ(ml->info().spacing.y, 1.0);
  EXPECT_DOUBLE_EQ(ml->info().mapping.toData(0.0), 0.0);
  EXPECT_DOUBLE_EQ(ml->info().mapping.toData(kInternalMax), 1.0);
}

TEST(Procedural, SameSpecGivesSameBytesAndSeedMatters) {
  for (const std::string name : {"angio", "head"}) {
    const std::vector<Scalar> a = readWhole(name + ":64:5");
    EXPECT_EQ(a, readWhole(name + ":64:5")) << name;
    EXPECT_NE(a, readWhole(name + ":64:6")) << name;
  }
  // The Marschner-Lobb signal has no random part: the seed leaves it unchanged.
  EXPECT_EQ(readWhole("marschner-lobb:48:1"), readWhole("marschner-lobb:48:2"));
}

TEST(Procedural, SlabOrderAndSizeDoNotChangeVoxels) {
  // 96 is not a multiple of the vessel bins or chunks, so capsules straddle every kind of border.
  for (const std::string text : {"angio:96:2", "head:80:2", "marschner-lobb:50"}) {
    const std::vector<Scalar> whole = readWhole(text);
    const std::unique_ptr<VolumeSource> source = make(text);
    EXPECT_EQ(readChunked(*source, 1), whole) << text;
    EXPECT_EQ(readChunked(*source, 7, true), whole) << text;
    EXPECT_EQ(readChunked(*source, 33), whole) << text;
  }
}

TEST(Procedural, AngioHasAirTissueContrastAndCalcium) {
  const std::unique_ptr<VolumeSource> source = make("angio:128");
  const std::vector<Scalar> v = readChunked(*source, 128);
  const double air = fraction(*source, v, -1100.0, -900.0);
  EXPECT_GT(air, 0.45);  // outside the body ellipse (pi * 0.44 * 0.34 of each slice is body)
  EXPECT_LT(air, 0.6);
  EXPECT_GT(fraction(*source, v, -150.0, -40.0), 0.03);  // subcutaneous fat
  EXPECT_GT(fraction(*source, v, 0.0, 100.0), 0.25);     // soft tissue
  const double contrast = fraction(*source, v, 300.0, 460.0);
  EXPECT_GT(contrast, 0.002);  // the vessel tree
  EXPECT_LT(contrast, 0.05);
  // Partial volume: the walls ramp from tissue to contrast instead of stepping.
  const double wall = fraction(*source, v, 120.0, 260.0);
  EXPECT_GT(wall, 0.15 * contrast);  // 0.32 at seed 1
  EXPECT_GT(fraction(*source, v, 800.0, 1400.0), 0.0);  // calcified spots
  EXPECT_EQ(fraction(*source, v, 1400.0, 3072.0), 0.0);
}

TEST(Procedural, AngioTrunkIsAtTheSameSpotAtEverySize) {
  // The tree is built in normalised coordinates, so its trunk starts where it does at any size.
  for (const std::string text : {"angio:64", "angio:128"}) {
    const std::unique_ptr<VolumeSource> source = make(text);
    const std::vector<Scalar> v = readChunked(*source, 16);
    EXPECT_GT(blockMean(*source, v, {0.0, 0.12, -0.9}), 250.0) << text;  // in the trunk
    EXPECT_NEAR(blockMean(*source, v, {0.0, -0.3, -0.9}), 40.0, 25.0) << text;  // behind: tissue
  }
}

TEST(Procedural, HeadHasAirBoneBrainAndCsfInProportion) {
  const std::unique_ptr<VolumeSource> source = make("head:128");
  const std::vector<Scalar> v = readChunked(*source, 128);
  const double air = fraction(*source, v, -1100.0, -500.0);
  EXPECT_GT(air, 0.6);
  EXPECT_LT(air, 0.75);
  const double bone = fraction(*source, v, 600.0, 1600.0);
  EXPECT_GT(bone, 0.03);
  EXPECT_LT(bone, 0.12);
  const double brain = fraction(*source, v, 15.0, 55.0);
  EXPECT_GT(brain, 0.12);
  EXPECT_LT(brain, 0.3);
  EXPECT_NEAR(blockMean(*source, v, {0.0, 0.0, 0.55}), 38.0, 4.0);    // grey matter, crown
  EXPECT_NEAR(blockMean(*source, v, {-0.3, 0.0, 0.1}), 28.0, 4.0);    // white matter
  EXPECT_NEAR(blockMean(*source, v, {-0.09, 0.02, 0.1}), 5.0, 4.0);   // lateral ventricle
  EXPECT_NEAR(blockMean(*source, v, {0.0, 0.0, 0.99}), -1000.0, 10.0);  // above the head
  EXPECT_GT(blockMean(*source, v, {0.0, 0.0, -0.78}), 600.0);  // skull base, the thick part
}

TEST(Procedural, TinyAndOddSizesWork) {
  for (const std::string& name : proceduralNames())
    for (const std::string size : {"1", "2", "3", "17"}) {
      const std::vector<Scalar> v = readWhole(name + ":" + size);
      const std::size_t n = std::stoul(size);
      EXPECT_EQ(v.size(), n * n * n) << name << ":" << size;
    }
}

TEST(Procedural, MarschnerLobbFormula) {
  EXPECT_DOUBLE_EQ(marschnerLobb(0.0, 0.0, 0.0), 0.6);  // (1 + 0.25 * 2) / 2.5
  EXPECT_NEAR(marschnerLobb(1.0, 0.0, 1.0), 0.2, 1e-12);  // axial term 0, radial 0.5
  EXPECT_NEAR(marschnerLobb(0.0, 0.0, -1.0), 1.0, 1e-12);  // the maximum
}

TEST(Procedural, MarschnerLobbVoxelsMatchTheFormula) {
  const std::unique_ptr<VolumeSource> source = make("marschner-lobb:41");
  const std::vector<Scalar> v = readChunked(*source, 5);
  const double n = 41.0;
  const auto centre = [n](std::uint32_t i) { return -1.0 + (i + 0.5) * 2.0 / n; };
  const std::uint32_t probes[][3] = {{0, 0, 0}, {40, 40, 40}, {20, 20, 20}, {3, 17, 29},
                                     {33, 9, 2}};
  for (const auto& p : probes) {
    const double truth = marschnerLobb(centre(p[0]), centre(p[1]), centre(p[2]));
    const Scalar s = v[(std::size_t(p[2]) * 41 + p[1]) * 41 + p[0]];
    EXPECT_NEAR(source->info().mapping.toData(s), truth, 0.5 / kInternalMax + 1e-12);
  }
}

}  // namespace
}  // namespace volroam
