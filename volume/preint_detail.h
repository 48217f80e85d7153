// Internals shared by the pre-integration builders: the TF as explicit linear segments (so a
// quadrature can evaluate one-sided limits at steps), segment pieces and their compositing, and
// the builders behind buildPreintegration().
#pragma once

#include <vector>

#include <glm/vec3.hpp>
#include <glm/vec4.hpp>

#include "volume/preintegration.h"

namespace volroam::preint {

// Opacity is clamped below 1 exactly as TransferFunction::extinction does.
inline constexpr double kMaxAlpha = 1.0 - 1e-12;

// One linear piece of the TF between two control point values (ends are open-ended constants).
struct TfSegment {
  double s0 = 0.0, s1 = 0.0;  // s0 < s1 (or +-infinity at the ends)
  glm::dvec4 rgba0{0.0}, rgba1{0.0};  // linear colour and alpha at s0 and s1 (one-sided)
};

class PiecewiseTf {
 public:
  explicit PiecewiseTf(const TransferFunction& tf);
  const std::vector<TfSegment>& segments() const { return segments_; }
  // Index of the segment that contains s; at a breakpoint the right-hand segment.
  int segmentAt(double s) const;
  // Colour and alpha inside segment `seg`, by its own linear formula (s clamped to it).
  glm::dvec4 evalIn(int seg, double s) const;
  double tauOf(double alpha) const;
  double reference() const { return reference_; }
  // Breakpoints strictly inside (lo, hi), increasing.
  void breakpoints(double lo, double hi, std::vector<double>& out) const;

 private:
  std::vector<TfSegment> segments_;
  std::vector<double> starts_;  // segments_[i].s0, for the search
  double reference_ = 1.0;
};

// A composited piece of ray: premultiplied colour and transmittance T = 1 - alpha.
struct Piece {
  double r = 0.0, g = 0.0, b = 0.0, t = 1.0;
};
// Front-to-back: `front` then `back`.
inline Piece over(const Piece& front, const Piece& back) {
  return {front.r + front.t * back.r, front.g + front.t * back.g, front.b + front.t * back.b,
          front.t * back.t};
}

// Adaptive Simpson for the segment s_f -> s_b of length h, split at TF breakpoints; `tolerance`
// is the absolute error allowed on each of r, g, b and alpha.
Piece integrateSegment(const PiecewiseTf& tf, double s_f, double s_b, double h, double tolerance);

// The homogeneous segment (s_f = s_b), exactly.
Piece homogeneous(const TransferFunction& tf, double s, double h);

void storeEntry(PreintTable& table, int slice, int i_f, int i_b, const Piece& p);
// Stores the windows of diagonal d: up[i] is entry (i, i+d), down[i] is entry (N-i, N-i-d),
// N = n-1 (windows over the backward pieces listed from the top bin down).
void storeDiagonal(PreintTable& table, int slice, int d, const std::vector<Piece>& up,
                   const std::vector<Piece>& down);

void buildReference(const TransferFunction& tf, const PreintSlices& slices, PreintTable& table,
                    int threads);
void buildLum(const TransferFunction& tf, const PreintSlices& slices, PreintTable& table,
              bool reuse);
void buildFast(const TransferFunction& tf, const PreintSlices& slices, PreintTable& table,
               int threads);

// Lum, Wilson & Ma's window: out[i] = pieces[i] o ... o pieces[i+d-1] for i = 0..size-d, by
// sliding (append the back piece, remove the front one by dividing by its transmittance).
void lumWindow(const std::vector<Piece>& pieces, int d, std::vector<Piece>& out);
// The same windows without division: block suffix and prefix composites, one `over` per window.
void blockWindow(const std::vector<Piece>& pieces, int d, std::vector<Piece>& out,
                 std::vector<Piece>& scratch);

}  // namespace volroam::preint
