// The cut update's floor test (volume/floor_test.h): the AVX2, SSE2 and plain paths give the
// same bit for every slot as the scalar test, on random terms with edge values, at every length
// (every tail and word boundary). tests/test_cut_update.cpp runs whole cut updates with each path.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <limits>
#include <random>
#include <string>
#include <vector>

#include "volume/floor_test.h"

namespace volroam {
namespace {

constexpr double kInf = std::numeric_limits<double>::infinity();

struct Terms {
  std::vector<double> err, dist, price, cost, coef, cdiag, creach;
  FloorTestSlots slots() const {
    return {.err = err.data(), .dist = dist.data(), .price = price.data(), .cost = cost.data(), .coef = coef.data(),
            .cdiag = cdiag.data(), .creach = creach.data(), .size = static_cast<std::uint32_t>(err.size())};
  }
};

// Terms as the refresh sees them (errors, distances, m(b) - 1, costs >= 0.25, coefficients),
// mixed with edge values: zeros (a zero cost, a zero denominator), a subnormal, huge and tiny
// magnitudes, negative errors, and infinite distances (the PI far away). No NaN in the input.
Terms randomTerms(std::mt19937_64& rng, std::uint32_t n) {
  std::uniform_real_distribution<double> u(0.0, 1.0);
  const double edges[] = {0.0, -0.0, 1.0, 1e-300, 4.9e-324, 1e300, 0.25, 7.0, 1e-9};
  auto pick = [&](double typical) {
    const double r = u(rng);
    if (r < 0.15) return edges[static_cast<std::size_t>(u(rng) * 9.0) % 9];
    return typical;
  };
  Terms t;
  for (std::uint32_t s = 0; s < n; ++s) {
    const double sgn = u(rng) < 0.1 ? -1.0 : 1.0;
    t.err.push_back(pick(sgn * std::pow(10.0, -6.0 + 6.0 * u(rng))));
    t.dist.push_back(u(rng) < 0.03 ? kInf : pick(300.0 * u(rng)));
    t.price.push_back(pick(std::floor(8.0 * u(rng))));
    t.cost.push_back(pick(0.25 + 8.0 * u(rng)));
    t.coef.push_back(pick((1.0 - 1e-6) * 32.0 * u(rng) * std::pow(10.0, -6.0 + 6.0 * u(rng))));
    t.cdiag.push_back(pick(1.0 + 60.0 * u(rng)));
    t.creach.push_back(pick(30.0 * u(rng)));
  }
  return t;
}

// The scalar test slot by slot: the reference every path must match.
std::vector<std::uint64_t> referenceBits(const Terms& t, double lambda, double floor_key) {
  std::vector<std::uint64_t> bits((t.err.size() + 63) / 64, 0);
  for (std::size_t s = 0; s < t.err.size(); ++s) {
    const double denom = t.cdiag[s] + (t.dist[s] + t.creach[s]);
    if (!pricedBelowFloor(t.err[s], denom, t.coef[s], t.price[s], t.cost[s], lambda, floor_key))
      bits[s / 64] |= std::uint64_t{1} << (s % 64);
  }
  return bits;
}

std::vector<std::uint64_t> pathBits(FloorTestPath path, const Terms& t, double lambda, double floor_key) {
  std::vector<std::uint64_t> bits((t.err.size() + 63) / 64, 0);
  floorTestKeepBits(path, t.slots(), lambda, floor_key, bits.data());
  return bits;
}

TEST(FloorTest, PathsResolveToWhatThisCpuRuns) {
  EXPECT_TRUE(floorTestPathAvailable(FloorTestPath::Plain));
  EXPECT_EQ(resolveFloorTestPath(FloorTestPath::Plain), FloorTestPath::Plain);
  const FloorTestPath fastest = resolveFloorTestPath(FloorTestPath::Fastest);
  EXPECT_NE(fastest, FloorTestPath::Fastest);
  EXPECT_TRUE(floorTestPathAvailable(fastest));
  if (floorTestPathAvailable(FloorTestPath::Avx2)) {
    EXPECT_EQ(fastest, FloorTestPath::Avx2);
  } else {
    EXPECT_NE(resolveFloorTestPath(FloorTestPath::Avx2), FloorTestPath::Avx2);
  }
#if defined(__x86_64__)
  EXPECT_TRUE(floorTestPathAvailable(FloorTestPath::Sse2));  // part of the x86-64 baseline
#endif
}

// Every path against the scalar reference, slot for slot, at every length from 0 to 300 (all
// tails of the 4- and 2-wide loops, word boundaries at 64, 128, ...), at floors and brick prices
// that leave some slots out and keep others, and at the edges: floor +inf and -inf (inf x 0 is
// NaN: every comparison false, on every path), lambda 0, huge and negative. (Without AVX2 the
// Avx2 request runs SSE2: PathsResolveToWhatThisCpuRuns.)
TEST(FloorTest, EveryPathGivesTheScalarBits) {
  std::mt19937_64 rng(2026);
  const double floors[] = {1e-4, -1e-4, 0.0, 3e-7, kInf, -kInf, 1e300};
  const double lambdas[] = {0.0, 1e-5, 2e-4, -1e-5, kInf, 1e-300};
  std::uint64_t kept = 0, left_out = 0;
  for (std::uint32_t n = 0; n <= 300; ++n) {
    const Terms t = randomTerms(rng, n);
    for (double floor_key : floors)
      for (double lambda : lambdas) {
        const std::vector<std::uint64_t> want = referenceBits(t, lambda, floor_key);
        for (FloorTestPath p : {FloorTestPath::Avx2, FloorTestPath::Sse2, FloorTestPath::Plain, FloorTestPath::Fastest})
          ASSERT_EQ(pathBits(p, t, lambda, floor_key), want)
              << floorTestPathName(p) << ", " << n << " slots, floor " << floor_key << ", lambda " << lambda;
        for (std::uint64_t w : want) kept += static_cast<std::uint64_t>(__builtin_popcountll(w));
        left_out += n;
      }
  }
  left_out -= kept;
  EXPECT_GT(kept, 10000u);  // both outcomes occur often
  EXPECT_GT(left_out, 10000u);
}

// Slots on the test's edge: each slot's coefficient is set where lhs = child - margin, then moved
// by -4 to +4 ulps, so the outcome hangs on the last bit of the arithmetic and a path that
// rounded differently (another order, a fused multiply-add) would give other bits.
TEST(FloorTest, PathsAgreeOnTheEdge) {
  std::mt19937_64 rng(77);
  std::uniform_int_distribution<int> ulps(-4, 4);
  const double lambda = 2e-5, floor_key = 1e-4;
  std::uint64_t kept = 0, total = 0;
  for (std::uint32_t n = 1; n <= 200; ++n) {
    Terms t = randomTerms(rng, n);
    for (std::uint32_t s = 0; s < n; ++s) {
      t.dist[s] = std::isfinite(t.dist[s]) ? t.dist[s] : 10.0;
      t.cost[s] = std::max(t.cost[s], 0.25);
      const double denom = t.cdiag[s] + (t.dist[s] + t.creach[s]);
      const double a = lambda * t.price[s], lim = floor_key * t.cost[s];
      const double lhs = (t.err[s] - a - lim) * denom;
      const double sum = (std::abs(t.err[s]) + std::abs(a) + std::abs(lim)) * denom;
      double child = (lhs + 1e-9 * sum) / (1.0 - 1e-9);  // child (1 - 1e-9) = lhs + margin's first part
      if (child < 0.0) child = (lhs + 1e-9 * sum) / (1.0 + 1e-9);
      for (int k = ulps(rng); k != 0; k += k > 0 ? -1 : 1) child = std::nextafter(child, k > 0 ? kInf : -kInf);
      t.coef[s] = child;
    }
    const std::vector<std::uint64_t> want = referenceBits(t, lambda, floor_key);
    for (FloorTestPath p : {FloorTestPath::Avx2, FloorTestPath::Sse2, FloorTestPath::Plain})
      ASSERT_EQ(pathBits(p, t, lambda, floor_key), want) << floorTestPathName(p) << ", " << n << " slots";
    for (std::uint64_t w : want) kept += static_cast<std::uint64_t>(__builtin_popcountll(w));
    total += n;
  }
  EXPECT_GT(kept, total / 5);  // the edge cuts both ways
  EXPECT_LT(kept, total - total / 5);
}

// Each path sets only its slots' bits and keeps the bits already set (the caller zeroes keep).
TEST(FloorTest, PathsOnlySetTheirSlotsBits) {
  std::mt19937_64 rng(5);
  for (std::uint32_t n : {1u, 3u, 5u, 63u, 64u, 65u, 130u}) {
    const Terms t = randomTerms(rng, n);
    const std::uint32_t words = (n + 63) / 64;
    for (FloorTestPath p : {FloorTestPath::Avx2, FloorTestPath::Sse2, FloorTestPath::Plain}) {
      std::vector<std::uint64_t> bits(words + 1, 0);
      bits[words] = 0xdeadbeefull;
      floorTestKeepBits(p, t.slots(), 1e-5, -kInf, bits.data());  // floor -inf: every slot is kept
      for (std::uint32_t s = 0; s < n; ++s) EXPECT_TRUE((bits[s / 64] >> (s % 64)) & 1u) << floorTestPathName(p);
      if (n % 64 != 0) {
        EXPECT_EQ(bits[words - 1] >> (n % 64), 0u) << floorTestPathName(p) << " " << n;
      }
      EXPECT_EQ(bits[words], 0xdeadbeefull) << floorTestPathName(p);
    }
  }
}

}  // namespace
}  // namespace volroam
