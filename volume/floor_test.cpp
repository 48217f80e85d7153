#include "volume/floor_test.h"

#include <algorithm>

#if defined(__x86_64__) && defined(__GNUC__)
#include <immintrin.h>
#define VOLROAM_FLOOR_TEST_X86 1
#else
#define VOLROAM_FLOOR_TEST_X86 0
#endif

namespace volroam {
namespace {

#if VOLROAM_FLOOR_TEST_X86
// Four slots a step in 256-bit registers. Compiled for AVX2 in this function only (the build
// stays baseline x86-64) and called only where the CPU has it; AVX2 enables no FMA, and ISO C++
// mode (CMAKE_CXX_EXTENSIONS OFF) contracts nothing, so every operation is the scalar one, in
// its order. The three-operand forms take the loads as memory operands: about 8 instructions a
// slot against 23 for SSE2. Returns the slots done (a multiple of 4; the rest are left to SSE2).
__attribute__((target("avx2"))) std::uint32_t keepBitsAvx2(const FloorTestSlots& a, double lambda, double floor_key,
                                                          std::uint64_t* keep) {
  const std::uint32_t n = a.size & ~3u;
  const __m256d lam = _mm256_set1_pd(lambda), flo = _mm256_set1_pd(floor_key), eps = _mm256_set1_pd(1e-9);
  const __m256d sign = _mm256_set1_pd(-0.0);
  for (std::uint32_t w = 0; w * 64 < n; ++w) {
    const std::uint32_t end = std::min(n, w * 64 + 64);
    std::uint64_t bits = 0;  // one word's bits in a register, stored once
    for (std::uint32_t s = w * 64; s < end; s += 4) {
      const __m256d err = _mm256_loadu_pd(a.err + s), dist = _mm256_loadu_pd(a.dist + s);
      const __m256d child = _mm256_loadu_pd(a.coef + s);
      const __m256d denom = _mm256_add_pd(_mm256_loadu_pd(a.cdiag + s), _mm256_add_pd(dist, _mm256_loadu_pd(a.creach + s)));
      const __m256d x = _mm256_mul_pd(lam, _mm256_loadu_pd(a.price + s));
      const __m256d lim = _mm256_mul_pd(flo, _mm256_loadu_pd(a.cost + s));
      const __m256d lhs = _mm256_mul_pd(_mm256_sub_pd(_mm256_sub_pd(err, x), lim), denom);
      const __m256d sum = _mm256_add_pd(_mm256_add_pd(_mm256_andnot_pd(sign, err), _mm256_andnot_pd(sign, x)),
                                        _mm256_andnot_pd(sign, lim));
      const __m256d margin = _mm256_mul_pd(eps, _mm256_add_pd(_mm256_mul_pd(sum, denom), _mm256_andnot_pd(sign, child)));
      // _CMP_LT_OS is SSE2's cmpltpd predicate.
      const auto below = static_cast<unsigned>(_mm256_movemask_pd(_mm256_cmp_pd(lhs, _mm256_sub_pd(child, margin), _CMP_LT_OS)));
      bits |= static_cast<std::uint64_t>(~below & 15u) << (s & 63u);
    }
    keep[w] |= bits;
  }
  return n;
}
#endif

#if defined(__SSE2__)
// Two slots a step from slot s (even), the loop the refresh ran before the AVX2 path.
std::uint32_t keepBitsSse2(const FloorTestSlots& a, double lambda, double floor_key, std::uint64_t* keep,
                           std::uint32_t s) {
  const std::uint32_t n = a.size;
  const __m128d lam = _mm_set1_pd(lambda), flo = _mm_set1_pd(floor_key), eps = _mm_set1_pd(1e-9);
  const __m128d sign = _mm_set1_pd(-0.0);
  for (; s + 2 <= n; s += 2) {  // s even: a pair's two bits lie in one word
    const __m128d err = _mm_loadu_pd(a.err + s), dist = _mm_loadu_pd(a.dist + s);
    const __m128d child = _mm_loadu_pd(a.coef + s);
    const __m128d denom = _mm_add_pd(_mm_loadu_pd(a.cdiag + s), _mm_add_pd(dist, _mm_loadu_pd(a.creach + s)));
    const __m128d x = _mm_mul_pd(lam, _mm_loadu_pd(a.price + s));
    const __m128d lim = _mm_mul_pd(flo, _mm_loadu_pd(a.cost + s));
    const __m128d lhs = _mm_mul_pd(_mm_sub_pd(_mm_sub_pd(err, x), lim), denom);
    const __m128d sum = _mm_add_pd(_mm_add_pd(_mm_andnot_pd(sign, err), _mm_andnot_pd(sign, x)), _mm_andnot_pd(sign, lim));
    const __m128d margin = _mm_mul_pd(eps, _mm_add_pd(_mm_mul_pd(sum, denom), _mm_andnot_pd(sign, child)));
    const auto below = static_cast<unsigned>(_mm_movemask_pd(_mm_cmplt_pd(lhs, _mm_sub_pd(child, margin))));
    keep[s >> 6] |= static_cast<std::uint64_t>(~below & 3u) << (s & 63u);
  }
  return s;
}
#endif

void keepBitsScalar(const FloorTestSlots& a, double lambda, double floor_key, std::uint64_t* keep, std::uint32_t s) {
  for (; s < a.size; ++s) {
    const double denom = a.cdiag[s] + (a.dist[s] + a.creach[s]);
    const bool below = pricedBelowFloor(a.err[s], denom, a.coef[s], a.price[s], a.cost[s], lambda, floor_key);
    keep[s >> 6] |= static_cast<std::uint64_t>(below ? 0u : 1u) << (s & 63u);
  }
}

bool cpuHasAvx2() {
#if VOLROAM_FLOOR_TEST_X86
  static const bool has = __builtin_cpu_supports("avx2");  // checks the OS saves the YMM registers too
  return has;
#else
  return false;
#endif
}

}  // namespace

std::string_view floorTestPathName(FloorTestPath p) {
  switch (p) {
    case FloorTestPath::Fastest: return "fastest";
    case FloorTestPath::Avx2: return "avx2";
    case FloorTestPath::Sse2: return "sse2";
    case FloorTestPath::Plain: return "plain";
  }
  return "?";
}

bool floorTestPathAvailable(FloorTestPath p) {
  switch (p) {
    case FloorTestPath::Fastest:
    case FloorTestPath::Plain: return true;
    case FloorTestPath::Avx2: return cpuHasAvx2();
    case FloorTestPath::Sse2:
#if defined(__SSE2__)
      return true;
#else
      return false;
#endif
  }
  return false;
}

FloorTestPath resolveFloorTestPath(FloorTestPath p) {
  if (p == FloorTestPath::Fastest) p = FloorTestPath::Avx2;
  if (p == FloorTestPath::Avx2 && !floorTestPathAvailable(p)) p = FloorTestPath::Sse2;
  if (p == FloorTestPath::Sse2 && !floorTestPathAvailable(p)) p = FloorTestPath::Plain;
  return p;
}

void floorTestKeepBits(FloorTestPath path, const FloorTestSlots& slots, double lambda, double floor_key,
                       std::uint64_t* keep) {
  path = resolveFloorTestPath(path);
  std::uint32_t s = 0;
#if VOLROAM_FLOOR_TEST_X86
  if (path == FloorTestPath::Avx2) s = keepBitsAvx2(slots, lambda, floor_key, keep);
#endif
#if defined(__SSE2__)
  if (path != FloorTestPath::Plain) s = keepBitsSse2(slots, lambda, floor_key, keep, s);
#endif
  keepBitsScalar(slots, lambda, floor_key, keep, s);
}

}  // namespace volroam
