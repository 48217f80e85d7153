// NRRD volumes through Teem: the only file that includes Teem. Teem reads the whole volume
// (attached or detached header, raw or gzip, multi-file data), which we convert to internal
// scalars under the value-range policy and free again.
#include <teem/nrrd.h>

#include <cstdlib>
#include <memory>

#include "volume/readers.h"
#include "volume/readers_convert.h"

namespace volroam {
namespace {

struct NrrdNuker {
  void operator()(Nrrd* n) const { nrrdNuke(n); }
};
using NrrdPtr = std::unique_ptr<Nrrd, NrrdNuker>;
struct IoStateNixer {
  void operator()(NrrdIoState* s) const { nrrdIoStateNix(s); }
};
using IoStatePtr = std::unique_ptr<NrrdIoState, IoStateNixer>;

// Teem's biff message is a stack of lines, outermost first; the last line names the actual
// problem, so that is the one line the user sees, without Teem's "[nrrd] function:" prefix.
std::string teemProblem() {
  char* raw = biffGetDone(NRRD);
  std::string text = raw ? raw : "";
  std::free(raw);
  while (!text.empty() && (text.back() == '\n' || text.back() == ' ')) text.pop_back();
  std::string line = text.substr(text.find_last_of('\n') == std::string::npos
                                     ? 0 : text.find_last_of('\n') + 1);
  if (line.rfind("[nrrd] ", 0) == 0) line.erase(0, 7);
  const auto colon = line.find(": ");
  if (colon != std::string::npos && line.find(' ') > colon) line.erase(0, colon + 2);
  if (line.empty()) return "unknown Teem error";
  // Teem words short data as I/O counts; say what it means for the file. (Teem 1.12~2016 leaks
  // its gzip stream state, about 56 KB, when a gzip read fails; LeakSanitizer shows it.)
  if (line.rfind("fread got only", 0) == 0 || line.rfind("expected ", 0) == 0)
    return "data is truncated (" + line + ")";
  return line;
}

std::string dimsText(glm::u32vec3 d) {
  return std::to_string(d.x) + "x" + std::to_string(d.y) + "x" + std::to_string(d.z);
}

bool hasSpaceDirections(const Nrrd& n) {
  if (n.spaceDim != 3) return false;
  for (unsigned a = 0; a < 3; ++a)
    for (unsigned c = 0; c < 3; ++c)
      if (!std::isfinite(n.axis[a].spaceDirection[c])) return false;
  return true;
}

// Spacing from "spacings" when present, else from the length of each space direction.
double axisSpacing(const Nrrd& n, unsigned a) {
  const double s = n.axis[a].spacing;
  if (std::isfinite(s) && s != 0.0) return std::abs(s);
  if (hasSpaceDirections(n)) {
    const double len = nrrdSpaceVecNorm(n.spaceDim, n.axis[a].spaceDirection);
    if (std::isfinite(len) && len > 0.0) return len;
  }
  return 1.0;
}

// physical_from_index: space directions as columns and space origin as translation when the
// header declares them; otherwise a diagonal of the spacings.
glm::dmat4 physicalFromIndex(const Nrrd& n, glm::dvec3 spacing) {
  glm::dmat4 m(1.0);
  if (hasSpaceDirections(n)) {
    for (unsigned a = 0; a < 3; ++a)
      for (unsigned c = 0; c < 3; ++c) m[a][c] = n.axis[a].spaceDirection[c];
  } else {
    for (int a = 0; a < 3; ++a) m[a][a] = spacing[a];
  }
  if (n.spaceDim == 3) {
    for (unsigned c = 0; c < 3; ++c)
      if (std::isfinite(n.spaceOrigin[c])) m[3][c] = n.spaceOrigin[c];
  }
  return m;
}

template <class T>
Expected<detail::Converted> convertNrrd(const Nrrd& n, std::size_t count, const std::string& what) {
  return detail::convertAll(static_cast<const T*>(n.data), count, {}, what);
}

// The project's names for the sample types (Teem's are C spellings like "unsigned short").
std::string typeName(int type) {
  switch (type) {
    case nrrdTypeChar: return "int8";
    case nrrdTypeUChar: return "uint8";
    case nrrdTypeShort: return "int16";
    case nrrdTypeUShort: return "uint16";
    case nrrdTypeInt: return "int32";
    case nrrdTypeUInt: return "uint32";
    case nrrdTypeLLong: return "int64";
    case nrrdTypeULLong: return "uint64";
    case nrrdTypeFloat: return "float32";
    case nrrdTypeDouble: return "float64";
    default: return airEnumStr(nrrdType, type);
  }
}

Expected<detail::Converted> convertByType(const Nrrd& n, std::size_t count, const std::string& path) {
  const std::string what = path + ": NRRD " + typeName(n.type) + " data";
  switch (n.type) {
    case nrrdTypeChar: return convertNrrd<std::int8_t>(n, count, what);
    case nrrdTypeUChar: return convertNrrd<std::uint8_t>(n, count, what);
    case nrrdTypeShort: return convertNrrd<std::int16_t>(n, count, what);
    case nrrdTypeUShort: return convertNrrd<std::uint16_t>(n, count, what);
    case nrrdTypeInt: return convertNrrd<std::int32_t>(n, count, what);
    case nrrdTypeUInt: return convertNrrd<std::uint32_t>(n, count, what);
    case nrrdTypeLLong: return convertNrrd<std::int64_t>(n, count, what);
    case nrrdTypeULLong: return convertNrrd<std::uint64_t>(n, count, what);
    case nrrdTypeFloat: return convertNrrd<float>(n, count, what);
    case nrrdTypeDouble: return convertNrrd<double>(n, count, what);
    default:
      return makeError(path + ": NRRD type " + airEnumStr(nrrdType, n.type) +
                       " is not supported (use a scalar integer or float type)");
  }
}

Expected<glm::u32vec3> checkShape(const Nrrd& n, const std::string& path) {
  if (n.dim != 3)
    return makeError(path + ": NRRD has dimension " + std::to_string(n.dim) +
                     "; only 3-D scalar volumes are supported");
  glm::u32vec3 dims;
  for (unsigned a = 0; a < 3; ++a) {
    if (n.axis[a].size == 0 || n.axis[a].size > 0xFFFFFFFFu)
      return makeError(path + ": NRRD axis " + std::to_string(a) + " has unsupported size " +
                       std::to_string(n.axis[a].size));
    dims[int(a)] = static_cast<std::uint32_t>(n.axis[a].size);
  }
  return dims;
}

}  // namespace

Expected<std::unique_ptr<VolumeSource>> openNrrd(const std::string& path) {
  NrrdPtr nrrd(nrrdNew());
  IoStatePtr io(nrrdIoStateNew());  // kept to report the encoding Teem read
  if (nrrdLoad(nrrd.get(), path.c_str(), io.get()) != 0)
    return makeError(path + ": cannot read NRRD: " + teemProblem());
  const Nrrd& n = *nrrd;
  VR_TRY(glm::u32vec3 dims, checkShape(n, path));
  VolumeInfo info;
  info.dims = dims;
  VR_TRY(detail::Converted converted, convertByType(n, info.voxelCount(), path));
  for (unsigned a = 0; a < 3; ++a) info.spacing[int(a)] = axisSpacing(n, a);
  info.physical_from_index = physicalFromIndex(n, info.spacing);
  info.mapping = converted.mapping;
  const char* encoding = io->encoding ? io->encoding->name : "unknown";
  info.description = "NRRD " + typeName(n.type) + " " + encoding + " " +
                     dimsText(dims) + " from " + path;
  return std::unique_ptr<VolumeSource>(
      std::make_unique<InMemoryVolume>(std::move(info), std::move(converted.samples)));
}

}  // namespace volroam
