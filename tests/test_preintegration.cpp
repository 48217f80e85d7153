// Pre-integration: the reference against closed forms, every builder against the reference on
// small tables (tolerances stated per case), the cases where Lum's division fails, the file
// format's validation, and the lookup.
#include <cmath>
#include <fstream>
#include <random>

#include <gtest/gtest.h>

#include "tests/test_support.h"
#include "volume/preint_detail.h"
#include "volume/preintegration.h"

namespace volroam {
namespace {

TransferFunction makeTf(std::vector<TfPoint> points, double reference = 1.0) {
  auto tf = TransferFunction::create(std::move(points), ColourSpace::LinearRec709, reference);
  EXPECT_TRUE(tf.ok()) << (tf.ok() ? "" : tf.error().message);
  return std::move(tf).value();
}

// Smooth, moderately transparent, colour varying: every method should work on it.
TransferFunction smoothTf() {
  return makeTf({{0.0, {0.1, 0.2, 0.9, 0.0}},
                 {0.3, {0.2, 0.8, 0.3, 0.05}},
                 {0.55, {0.9, 0.6, 0.1, 0.02}},
                 {0.8, {1.0, 0.2, 0.2, 0.12}},
                 {1.0, {0.9, 0.9, 0.9, 0.04}}});
}

PreintTable build(const TransferFunction& tf, PreintSpec spec, PreintMethod method, int threads = 2) {
  auto t = buildPreintegration(tf, spec, {method, threads});
  EXPECT_TRUE(t.ok()) << (t.ok() ? "" : t.error().message);
  return std::move(t).value();
}

PreintSpec spec(int n, PreintLayout layout, int k, double h0 = 1.0) {
  PreintSpec s;
  s.n = n;
  s.layout = layout;
  s.k = k;
  s.h0 = h0;
  return s;
}

TEST(PreintReference, ConstantAlphaLinearColourMatchesClosedForm) {
  const TransferFunction tf = makeTf({{0.0, {0.0, 0.5, 1.0, 0.3}}, {1.0, {1.0, 0.5, 0.0, 0.3}}});
  const double tau = -std::log(0.7);
  for (double h : {0.25, 1.0, 7.0, 40.0}) {
    const double sf = 0.2, sb = 0.9;
    const glm::dvec4 e = preintegrateSegment(tf, sf, sb, h);
    // c(t) = c0 + dc t/h: int c tau e^{-tau t} = c0 (1 - e^{-tau h}) + dc/h (1 - e^{-tau h}(1 + tau h))/tau
    const double T = std::exp(-tau * h);
    const double red = sf * (1 - T) + (sb - sf) / h * (1 - T * (1 + tau * h)) / tau;
    EXPECT_NEAR(e.a, 1 - T, 5e-8) << h;
    EXPECT_NEAR(e.r, red, 5e-8) << h;
    EXPECT_NEAR(e.g, 0.5 * (1 - T), 5e-8) << h;
  }
}

TEST(PreintReference, LinearAlphaOpacityMatchesClosedForm) {
  // alpha linear 0 -> 0.9 over [0, 1]: int_0^1 -ln(1 - 0.9 s) ds = ((1 - 0.9) ln(0.1) + 0.9) / 0.9.
  const TransferFunction tf = makeTf({{0.0, {1.0, 1.0, 1.0, 0.0}}, {1.0, {1.0, 1.0, 1.0, 0.9}}});
  const double od_per_h = (0.1 * std::log(0.1) + 0.9) / 0.9;
  for (double h : {0.5, 3.0}) {
    const glm::dvec4 e = preintegrateSegment(tf, 0.0, 1.0, h);
    EXPECT_NEAR(e.a, 1 - std::exp(-od_per_h * h), 5e-8);
    EXPECT_NEAR(e.r, e.a, 5e-8);  // white: C = alpha
  }
}

TEST(PreintTf, SegmentsMatchTransferFunction) {
  const TransferFunction tf = makeTf({{0.1, {0.1, 0.2, 0.3, 0.0}},
                                      {0.4, {0.5, 0.5, 0.5, 0.5}},
                                      {0.4, {1.0, 0.0, 0.0, 0.9}},
                                      {0.9, {0.0, 1.0, 0.0, 0.1}}});
  const preint::PiecewiseTf p(tf);
  for (double s = -0.2; s < 1.2; s += 0.0137) {
    const glm::dvec4 a = tf.evaluate(s), b = p.evalIn(p.segmentAt(s), s);
    for (int c = 0; c < 4; ++c) EXPECT_NEAR(a[c], b[c], 1e-14) << s;
  }
}

TEST(PreintWindow, BlockAndLumWindowsEqualDirectCompositing) {
  std::mt19937 rng(7);
  std::uniform_real_distribution<double> u(0.05, 0.95);
  std::vector<preint::Piece> pieces(23);
  for (auto& p : pieces) p = {u(rng) * 0.3, u(rng) * 0.3, u(rng) * 0.3, u(rng)};
  std::vector<preint::Piece> lum, block, scratch;
  for (int d : {1, 2, 5, 11, 12, 22, 23}) {
    preint::lumWindow(pieces, d, lum);
    preint::blockWindow(pieces, d, block, scratch);
    ASSERT_EQ(block.size(), pieces.size() - d + 1);
    for (std::size_t i = 0; i < block.size(); ++i) {
      preint::Piece w;
      for (int j = 0; j < d; ++j) w = preint::over(w, pieces[i + j]);
      EXPECT_NEAR(block[i].r, w.r, 1e-14);
      EXPECT_NEAR(block[i].t, w.t, 1e-14);
      EXPECT_NEAR(lum[i].g, w.g, 1e-10);
      EXPECT_NEAR(lum[i].t, w.t, 1e-12);
    }
  }
}

// Every method against the reference on small tables of both 3D layouts.
TEST(PreintMethods, AllMethodsMatchReferenceOnSmoothTf) {
  const TransferFunction tf = smoothTf();
  for (PreintLayout layout : {PreintLayout::Exponential, PreintLayout::Uniform}) {
    const PreintSpec s = spec(24, layout, 3);
    const PreintTable ref = build(tf, s, PreintMethod::Reference);
    for (PreintMethod m : {PreintMethod::Naive, PreintMethod::Reuse, PreintMethod::Fast}) {
      const PreintError e = comparePreintTables(build(tf, s, m), ref);
      const double tol = m == PreintMethod::Fast ? 1e-6 : 1e-5;
      EXPECT_EQ(e.non_finite, 0u) << preintMethodName(m);
      EXPECT_LT(e.max_abs, tol) << preintMethodName(m) << " " << preintLayoutName(layout);
    }
  }
}

TEST(PreintMethods, FastSingleAndTwoThreadsAgree) {
  const TransferFunction tf = smoothTf();
  const PreintSpec s = spec(40, PreintLayout::Uniform, 4);
  const PreintError e = comparePreintTables(build(tf, s, PreintMethod::Fast, 1), build(tf, s, PreintMethod::Fast, 2));
  EXPECT_EQ(e.max_abs, 0.0);
}

TEST(PreintMethods, HomogeneousDiagonalIsExact) {
  const TransferFunction tf = smoothTf();
  const PreintSpec s = spec(17, PreintLayout::Exponential, 4);
  const PreintTable t = build(tf, s, PreintMethod::Fast);
  for (int j = 0; j < t.slices(); ++j) {
    for (int i = 0; i < t.n(); ++i) {
      const glm::dvec4 c = tf.evaluate(t.node(i));
      const double alpha = 1 - std::exp(-tf.extinction(t.node(i)) * t.h()[j]);
      const glm::vec4 e = t.entry(j, i, i);
      EXPECT_NEAR(e.a, alpha, 1e-7);
      EXPECT_NEAR(e.r, c.r * alpha, 1e-7);
    }
  }
}

TEST(PreintMethods, TfZeroAlmostEverywhere) {
  // One narrow bump between nodes; everything not crossing it must be exactly transparent.
  const TransferFunction tf = makeTf({{0.0, {1.0, 1.0, 1.0, 0.0}},
                                      {0.61, {1.0, 1.0, 1.0, 0.0}},
                                      {0.615, {1.0, 0.3, 0.1, 0.8}},
                                      {0.62, {1.0, 1.0, 1.0, 0.0}},
                                      {1.0, {1.0, 1.0, 1.0, 0.0}}});
  const PreintSpec s = spec(20, PreintLayout::Exponential, 4);
  const PreintTable ref = build(tf, s, PreintMethod::Reference);
  const PreintTable fast = build(tf, s, PreintMethod::Fast);
  EXPECT_LT(comparePreintTables(fast, ref).max_abs, 1e-6);
  EXPECT_LT(comparePreintTables(build(tf, s, PreintMethod::Naive), ref).max_abs, 1e-5);
  EXPECT_EQ(fast.entry(3, 2, 9), glm::vec4(0.0f));  // s in [0.105, 0.47]: clear
  EXPECT_GT(fast.entry(3, 11, 12).a, 0.01f);        // crosses the bump
}

TEST(PreintMethods, StepDiscontinuityOnAndBetweenNodes) {
  // n = 21: nodes at multiples of 0.05, so the step at 0.45 is on a node and 0.7321 between nodes.
  const TransferFunction tf = makeTf({{0.0, {0.2, 0.2, 1.0, 0.02}},
                                      {0.45, {0.2, 0.4, 1.0, 0.05}},
                                      {0.45, {1.0, 0.1, 0.1, 0.6}},
                                      {0.7321, {0.9, 0.3, 0.1, 0.4}},
                                      {0.7321, {0.1, 1.0, 0.1, 0.03}},
                                      {1.0, {0.1, 1.0, 0.4, 0.1}}});
  const PreintSpec s = spec(21, PreintLayout::Exponential, 4);
  const PreintTable ref = build(tf, s, PreintMethod::Reference);
  EXPECT_LT(comparePreintTables(build(tf, s, PreintMethod::Fast), ref).max_abs, 1e-6);
  EXPECT_LT(comparePreintTables(build(tf, s, PreintMethod::Reuse), ref).max_abs, 1e-5);
}

TEST(PreintMethods, NotAPowerOfTwo) {
  const TransferFunction tf = smoothTf();
  for (int n : {2, 3, 37}) {
    const PreintSpec s = spec(n, PreintLayout::Uniform, 3, 0.5);
    const PreintTable ref = build(tf, s, PreintMethod::Reference);
    EXPECT_LT(comparePreintTables(build(tf, s, PreintMethod::Fast), ref).max_abs, 1e-6) << n;
    EXPECT_LT(comparePreintTables(build(tf, s, PreintMethod::Naive), ref).max_abs, 1e-5) << n;
  }
}

// Lum's window divides by the front piece's transmittance: for dense TFs rounding errors grow
// by exp(optical depth) along a diagonal, or the division is 0/0. Ours does not divide.
TEST(PreintFailures, HighExtinctionBreaksLumNotFast) {
  const TransferFunction tf = makeTf({{0.0, {0.2, 0.3, 0.9, 0.9}},
                                      {0.5, {0.9, 0.5, 0.2, 0.99}},
                                      {1.0, {0.6, 0.9, 0.3, 0.95}}});
  const PreintSpec s = spec(32, PreintLayout::Exponential, 6);
  const PreintTable ref = build(tf, s, PreintMethod::Reference);
  const PreintError naive = comparePreintTables(build(tf, s, PreintMethod::Naive), ref);
  EXPECT_TRUE(naive.non_finite > 0 || naive.max_abs > 1e-2) << naive.max_abs;
  EXPECT_LT(comparePreintTables(build(tf, s, PreintMethod::Fast), ref).max_abs, 1e-5);
}

TEST(PreintFailures, NearZeroWidthSpikeBreaksLumNotFast) {
  // An opaque shell 2e-5 wide in a faint background (reference length 1e-4 voxels).
  const TransferFunction tf = makeTf({{0.0, {0.2, 0.2, 0.8, 2e-6}},
                                      {0.43, {1.0, 1.0, 1.0, 2e-6}},
                                      {0.43001, {1.0, 0.5, 0.2, 0.999}},
                                      {0.43002, {1.0, 1.0, 1.0, 2e-6}},
                                      {1.0, {0.3, 0.9, 0.3, 2e-6}}},
                                     1e-4);
  const PreintSpec s = spec(20, PreintLayout::Exponential, 6);
  const PreintTable ref = build(tf, s, PreintMethod::Reference);
  const PreintError naive = comparePreintTables(build(tf, s, PreintMethod::Naive), ref);
  EXPECT_TRUE(naive.non_finite > 0 || naive.max_abs > 1e-2) << naive.max_abs;
  EXPECT_LT(comparePreintTables(build(tf, s, PreintMethod::Fast), ref).max_abs, 1e-5);
}

TEST(PreintLookup, InterpolatesBilinearlyAndBetweenSlices) {
  const TransferFunction tf = smoothTf();
  const PreintTable t = build(tf, spec(9, PreintLayout::Exponential, 3), PreintMethod::Fast);
  // At nodes and slice steps the lookup returns the entry.
  EXPECT_EQ(t.lookup(t.node(2), t.node(5), 2.0), t.entry(1, 2, 5));
  // Halfway between two slices (h = 3 between 2 and 4) and between nodes.
  const double sf = 0.5 * (t.node(2) + t.node(3)), sb = t.node(6) + 0.25 * (t.node(7) - t.node(6));
  auto bil = [&](int j) {
    const glm::vec4 lo = 0.5f * (t.entry(j, 2, 6) + t.entry(j, 3, 6));
    const glm::vec4 hi = 0.5f * (t.entry(j, 2, 7) + t.entry(j, 3, 7));
    return 0.75f * lo + 0.25f * hi;
  };
  const glm::vec4 want = 0.5f * (bil(1) + bil(2)), got = t.lookup(sf, sb, 3.0);
  for (int c = 0; c < 4; ++c) EXPECT_NEAR(got[c], want[c], 1e-6);
  // Below the first slice towards the exact 0 at h = 0; above the last clamps.
  const glm::vec4 low = t.lookup(t.node(4), t.node(1), 0.25), first = t.entry(0, 4, 1);
  EXPECT_NEAR(low.a, 0.25f * first.a, 1e-7);
  EXPECT_EQ(t.lookup(t.node(4), t.node(1), 100.0), t.entry(2, 4, 1));
  // The interpolated opacity is close to the exact one for a step between slices.
  const double exact = preintegrateSegment(tf, t.node(2), t.node(5), 3.0).a;
  EXPECT_NEAR(t.lookup(t.node(2), t.node(5), 3.0).a, exact, 0.02);
}

TEST(PreintFile, RoundTripAndValidation) {
  test::ScratchDir dir("preint");
  const TransferFunction tf = smoothTf();
  const PreintTable t = build(tf, spec(12, PreintLayout::Uniform, 2), PreintMethod::Fast);
  const auto path = dir / "t.preint";
  ASSERT_TRUE(writePreintTable(t, path).ok());
  EXPECT_FALSE(std::filesystem::exists(dir / "t.preint.tmp"));
  auto back = readPreintTable(path);
  ASSERT_TRUE(back.ok()) << back.error().message;
  EXPECT_EQ(back->n(), 12);
  EXPECT_EQ(back->layout(), PreintLayout::Uniform);
  EXPECT_EQ(back->h(), t.h());
  EXPECT_EQ(back->data(), t.data());

  std::ifstream in(path, std::ios::binary);
  const std::string bytes((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  auto expectError = [&](const std::string& content, const std::string& what) {
    const auto bad = dir / "bad.preint";
    test::writeFile(bad, content);
    auto r = readPreintTable(bad);
    ASSERT_FALSE(r.ok()) << what;
    EXPECT_NE(r.error().message.find(what), std::string::npos) << r.error().message;
  };
  expectError(bytes.substr(0, bytes.size() - 100), "truncated");
  expectError(bytes.substr(0, 20), "truncated header");
  std::string flipped = bytes;
  flipped[200] = static_cast<char>(flipped[200] ^ 0x10);
  expectError(flipped, "checksum");
  std::string magic = bytes;
  magic[0] = 'X';
  expectError(magic, "magic");
  std::string version = bytes;
  version[8] = 7;
  expectError(version, "version");
  expectError(bytes + "x", "trailing");
  EXPECT_FALSE(readPreintTable(dir / "missing.preint").ok());
}

TEST(PreintSpecs, BadInputIsAnError) {
  const TransferFunction tf = smoothTf();
  PreintSpec s = spec(1, PreintLayout::TwoD, 1);
  EXPECT_FALSE(buildPreintegration(tf, s).ok());
  s = spec(8, PreintLayout::Exponential, 0);
  EXPECT_FALSE(buildPreintegration(tf, s).ok());
  s = spec(8, PreintLayout::TwoD, 1);
  s.s_min = 2.0;
  EXPECT_FALSE(buildPreintegration(tf, s).ok());
  EXPECT_FALSE(parsePreintMethod("lum").ok());
  EXPECT_FALSE(parsePreintLayout("3d").ok());
  const auto slices = preintSlices(spec(8, PreintLayout::Uniform, 3, 1.0));
  ASSERT_TRUE(slices.ok());
  EXPECT_EQ(slices->h.size(), 6u);
  EXPECT_DOUBLE_EQ(slices->h.back(), 4.0);
}

}  // namespace
}  // namespace volroam

namespace volroam {
namespace {

TEST(PreintCli, BuildsChecksAndRejectsBadInput) {
  test::ScratchDir dir("preint-cli");
  test::writeFile(dir / "tf.json", R"({"colour_space": "linear", "points": [
      {"value": 0, "rgba": [0.1, 0.2, 0.9, 0.0]}, {"value": 100, "rgba": [1.0, 0.5, 0.1, 0.3]}]})");
  const std::string tf = (dir / "tf.json").string(), out = (dir / "t.preint").string();
  auto r = test::runVolroam("preint --tf " + tf + " --n 24 --layout exponential --k 4 --method fast --out " +
                            out + " --check");
  ASSERT_EQ(r.exit_code, 0) << r.output;
  EXPECT_NE(r.output.find("max abs error"), std::string::npos) << r.output;
  auto t = readPreintTable(out);
  ASSERT_TRUE(t.ok()) << t.error().message;
  EXPECT_EQ(t->slices(), 4);
  EXPECT_DOUBLE_EQ(t->sMax(), 100.0);
  r = test::runVolroam("preint --tf " + tf + " --n 8 --method lum --out " + out);
  EXPECT_NE(r.exit_code, 0);
  EXPECT_NE(r.output.find("unknown pre-integration method"), std::string::npos) << r.output;
  r = test::runVolroam("preint --tf " + tf + " --n 8 --range 5 --out " + out);
  EXPECT_NE(r.exit_code, 0);
  EXPECT_NE(r.output.find("--range"), std::string::npos) << r.output;
}

}  // namespace
}  // namespace volroam
