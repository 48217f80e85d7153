// The upload-priced floor test of the cut update's refresh (CutUpdater::floorTestSlots) over the
// splittable cut nodes' structure-of-arrays slots: one scalar test and the same operations two
// slots a step (SSE2) or four (AVX2, chosen at run time), which give the same bits.
#pragma once

#include <cmath>
#include <cstdint>
#include <string_view>

namespace volroam {

// The split key's bound (err - child / denom - lambda price) / cost clearly below floor_key,
// without its two divisions: (err - lambda price - floor_key cost) denom < child - margin, the
// margin 1e-9 of the terms' magnitudes (their rounding). Every path below evaluates exactly these
// operations in this order (no fused multiply-add), so the result is the same bit for bit.
inline bool pricedBelowFloor(double err, double denom, double child, double price, double cost, double lambda,
                             double floor_key) {
  const double a = lambda * price, lim = floor_key * cost;
  const double lhs = (err - a - lim) * denom;
  const double margin = 1e-9 * ((std::abs(err) + std::abs(a) + std::abs(lim)) * denom + std::abs(child));
  return lhs < child - margin;
}

// The slots' terms, one array each, `size` slots: denom = cdiag + (dist + creach), child = coef.
struct FloorTestSlots {
  const double* err = nullptr;
  const double* dist = nullptr;
  const double* price = nullptr;
  const double* cost = nullptr;
  const double* coef = nullptr;
  const double* cdiag = nullptr;
  const double* creach = nullptr;
  std::uint32_t size = 0;
};

// Which code runs the test. Fastest: AVX2 where the CPU has it, else SSE2 (x86-64 always has
// it), else plain C++ (Plain); the others run that path (tests compare them), or the best available below it.
enum class FloorTestPath { Fastest, Avx2, Sse2, Plain };
std::string_view floorTestPathName(FloorTestPath p);
bool floorTestPathAvailable(FloorTestPath p);  // compiled in and supported by this CPU
FloorTestPath resolveFloorTestPath(FloorTestPath p);  // never Fastest

// Sets bit s (word s / 64, bit s % 64) of `keep` for every slot s that is not below the floor
// (it may reach it: its node is keyed into S's queue). keep holds (size + 63) / 64 words, zeroed
// by the caller. `path` is resolved (resolveFloorTestPath) first.
void floorTestKeepBits(FloorTestPath path, const FloorTestSlots& slots, double lambda, double floor_key,
                       std::uint64_t* keep);

}  // namespace volroam
