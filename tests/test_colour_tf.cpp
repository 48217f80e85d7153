// CIELUV against published reference values; transfer function parsing, evaluation, transparency.
#include <gtest/gtest.h>
#include <nlohmann/json.hpp>

#include "volume/colour.h"
#include "volume/transfer_function.h"

namespace volroam {
namespace {

void expectLuv(glm::dvec3 srgb, glm::dvec3 expected) {
  const glm::dvec3 lin{srgbToLinear(srgb.r), srgbToLinear(srgb.g), srgbToLinear(srgb.b)};
  const glm::dvec3 luv = linearRgbToLuv(lin);
  EXPECT_NEAR(luv.x, expected.x, 0.05);
  EXPECT_NEAR(luv.y, expected.y, 0.05);
  EXPECT_NEAR(luv.z, expected.z, 0.05);
}

TEST(Cieluv, PublishedSrgbPrimaries) {
  // Reference values for sRGB (D65) primaries, e.g. Lindbloom's and EasyRGB's calculators.
  expectLuv({1, 1, 1}, {100.0, 0.0, 0.0});
  expectLuv({1, 0, 0}, {53.24, 175.01, 37.76});
  expectLuv({0, 1, 0}, {87.73, -83.07, 107.41});
  expectLuv({0, 0, 1}, {32.30, -9.40, -130.35});
  expectLuv({0, 0, 0}, {0.0, 0.0, 0.0});
}

TEST(Cieluv, DeltaEIsEuclideanAndSymmetric) {
  const glm::dvec3 a = linearRgbToLuv({0.2, 0.4, 0.6}), b = linearRgbToLuv({0.3, 0.1, 0.0});
  EXPECT_DOUBLE_EQ(deltaELuv(a, b), deltaELuv(b, a));
  EXPECT_DOUBLE_EQ(deltaELuv(a, a), 0.0);
  EXPECT_NEAR(deltaELuv({0, 0, 0}, {3, 4, 0}), 5.0, 1e-12);
}

TEST(Cieluv, SrgbRoundTrip) {
  for (double v = 0.0; v <= 1.0; v += 0.01) EXPECT_NEAR(linearToSrgb(srgbToLinear(v)), v, 1e-12);
}

nlohmann::json tfJson() {
  return nlohmann::json::parse(R"({"colour_space": "linear", "points": [
    {"value": 0, "rgba": [0, 0, 0, 0]}, {"value": 100, "rgba": [1, 0.5, 0, 0.5]},
    {"value": 100, "rgba": [0, 0, 1, 1]}, {"value": 200, "rgba": [0, 0, 1, 0]}]})");
}

TEST(TransferFunction, EvaluatesPiecewiseLinearWithStep) {
  auto tf = TransferFunction::fromJson(tfJson(), "tf.json");
  ASSERT_TRUE(tf.ok()) << tf.error().message;
  EXPECT_NEAR(tf->evaluate(50).a, 0.25, 1e-12);
  EXPECT_NEAR(tf->evaluate(50).r, 0.5, 1e-12);
  EXPECT_NEAR(tf->evaluate(100).b, 1.0, 1e-12);  // right side of the step
  EXPECT_NEAR(tf->evaluate(99.999).r, 1.0, 1e-3);
  EXPECT_NEAR(tf->evaluate(150).a, 0.5, 1e-12);
  EXPECT_EQ(tf->evaluate(-10).a, 0.0);   // clamped to the end points
  EXPECT_EQ(tf->evaluate(500).a, 0.0);
  EXPECT_NEAR(tf->extinction(50), -std::log(0.75), 1e-12);
}

TEST(TransferFunction, SrgbColoursAreLinearised) {
  auto j = tfJson();
  j["colour_space"] = "srgb";
  auto tf = TransferFunction::fromJson(j, "tf.json");
  ASSERT_TRUE(tf.ok());
  EXPECT_NEAR(tf->evaluate(100).b, 1.0, 1e-12);
  EXPECT_NEAR(tf->evaluate(99.99999).g, srgbToLinear(0.5), 1e-5);
  auto again = TransferFunction::fromJson(tf->toJson(), "round-trip");
  ASSERT_TRUE(again.ok());
  EXPECT_NEAR(again->evaluate(42).g, tf->evaluate(42).g, 1e-12);
}

void expectBad(nlohmann::json j, const std::string& needle) {
  auto tf = TransferFunction::fromJson(j, "bad.json");
  ASSERT_FALSE(tf.ok()) << "accepted a bad TF, expected: " << needle;
  EXPECT_NE(tf.error().message.find("bad.json"), std::string::npos) << tf.error().message;
  EXPECT_NE(tf.error().message.find(needle), std::string::npos) << tf.error().message;
}

TEST(TransferFunction, RejectsBadInput) {
  auto j = tfJson();
  std::swap(j["points"][0], j["points"][3]);
  expectBad(j, "not sorted");
  j = tfJson();
  j["points"][1]["rgba"][3] = 1.5;
  expectBad(j, "outside [0,1]");
  j = tfJson();
  j.erase("points");
  expectBad(j, "missing 'points'");
  j = tfJson();
  j["points"] = nlohmann::json::array({j["points"][0]});
  expectBad(j, "at least 2");
  j = tfJson();
  j["points"][2].erase("value");
  expectBad(j, "value");
  j = tfJson();
  j["colour_space"] = "acescg-ish";
  expectBad(j, "colour_space");
  j = tfJson();
  j["points"][3]["value"] = 100;
  expectBad(j, "more than two points");
  expectBad(nlohmann::json::array(), "JSON object");
}

TEST(OpacityPrefix, RangesAgainstBruteForce) {
  auto tf = TransferFunction::fromJson(tfJson(), "tf.json");
  ASSERT_TRUE(tf.ok());
  ValueMapping m;  // identity
  OpacityPrefix prefix(*tf, m);
  EXPECT_TRUE(prefix.transparent(0, 0));
  EXPECT_FALSE(prefix.transparent(0, 1));
  EXPECT_TRUE(prefix.transparent(200, 60000));
  EXPECT_FALSE(prefix.transparent(199, 60000));
  EXPECT_FALSE(prefix.transparent(150, 150));
  for (int lo = 0; lo < 220; lo += 7)
    for (int hi = lo; hi < 230; hi += 5) {
      bool visible = false;
      for (double s = lo; s <= hi; s += 0.25) visible |= tf->evaluate(s).a > 0.0;
      EXPECT_EQ(prefix.transparent(Scalar(lo), Scalar(hi)), !visible) << lo << ".." << hi;
    }
}

TEST(OpacityPrefix, NarrowSpikeBetweenIntegersIsVisible) {
  auto tf = TransferFunction::create({{10.2, {1, 1, 1, 0}}, {10.5, {1, 1, 1, 1}}, {10.8, {1, 1, 1, 0}}},
                                     ColourSpace::LinearRec709);
  ASSERT_TRUE(tf.ok());
  OpacityPrefix prefix(*tf, ValueMapping{});
  EXPECT_FALSE(prefix.transparent(10, 11));
  EXPECT_TRUE(prefix.transparent(11, 20));
  EXPECT_TRUE(prefix.transparent(0, 10));
}

}  // namespace
}  // namespace volroam
