// NIfTI-1 and NIfTI-2 volumes (.nii, .nii.gz) through the nifti2 library: the only file that
// includes it. 4-D (and higher) files are read as their first volume, said in the description.
// nifti2 reports failures on stderr in its own words, so it is silenced and the header is
// checked here first to give one line that names the file and the problem.
#include <nifti2_io.h>
#include <zlib.h>

#include <algorithm>
#include <array>
#include <cstring>
#include <filesystem>
#include <memory>

#include "volume/readers.h"
#include "volume/readers_convert.h"

namespace volroam {
namespace {

struct NimFree {
  void operator()(nifti_image* nim) const { nifti_image_free(nim); }
};
using NimPtr = std::unique_ptr<nifti_image, NimFree>;

// The first 540 bytes (or fewer when the file is shorter); gzopen reads plain files too.
Expected<std::string> readHeaderBytes(const std::string& path) {
  std::error_code ec;
  if (std::filesystem::exists(path, ec) && !std::filesystem::is_regular_file(path, ec))
    return makeError(path + ": not a regular file");
  gzFile gz = gzopen(path.c_str(), "rb");
  if (!gz) return makeError(path + ": cannot open: " + std::strerror(errno));
  std::string bytes(540, '\0');
  const int got = gzread(gz, bytes.data(), static_cast<unsigned>(bytes.size()));
  gzclose(gz);
  bytes.resize(static_cast<std::size_t>(std::max(got, 0)));
  return bytes;
}

// A header field in native order; swapped when the file's byte order is not the machine's.
template <class T>
T field(const std::string& bytes, std::size_t offset, bool swapped) {
  std::array<char, sizeof(T)> raw;
  std::memcpy(raw.data(), bytes.data() + offset, sizeof(T));
  if (swapped) std::reverse(raw.begin(), raw.end());
  T value;
  std::memcpy(&value, raw.data(), sizeof(T));
  return value;
}

// dim[0] is the rank and dim[1..rank] the sizes; nifti2 rejects bad ones without saying why.
template <class T>
Status checkDimFields(const std::string& bytes, std::size_t offset, bool swapped,
                      const std::string& path) {
  const auto rank = static_cast<std::int64_t>(field<T>(bytes, offset, swapped));
  if (rank < 1 || rank > 7)
    return makeError(path + ": bad NIfTI header: dim[0] is " + std::to_string(rank) +
                     " (expected 1 to 7)");
  for (std::int64_t a = 1; a <= rank; ++a) {
    const auto d = static_cast<std::int64_t>(field<T>(bytes, offset + sizeof(T) * std::size_t(a), swapped));
    if (d < 1)
      return makeError(path + ": bad NIfTI header: dim[" + std::to_string(a) + "] is " +
                       std::to_string(d) + " (expected a positive size)");
  }
  return Ok{};
}

// Checks what nifti2 would reject silently once its messages are off: sizeof_hdr (348 or 540,
// in either byte order), a complete header, and sane dims. Returns the NIfTI version; nifti2
// 3.0.1 reports NIfTI-2 files as nifti_type 1, so the version is taken from sizeof_hdr here.
Expected<int> checkHeader(const std::string& path) {
  VR_TRY(const std::string bytes, readHeaderBytes(path));
  if (bytes.size() < 4)
    return makeError(path + ": too short for a NIfTI header (" + std::to_string(bytes.size()) +
                     " bytes)");
  const auto size_field = field<std::int32_t>(bytes, 0, false);
  const auto size_swapped = field<std::int32_t>(bytes, 0, true);
  const bool swapped = size_field != 348 && size_field != 540;
  const std::int32_t size = swapped ? size_swapped : size_field;
  if (size != 348 && size != 540)
    return makeError(path + ": not a NIfTI file: sizeof_hdr is " + std::to_string(size_field) +
                     " (expected 348 for NIfTI-1 or 540 for NIfTI-2)");
  if (bytes.size() < std::size_t(size))
    return makeError(path + ": truncated NIfTI header: " + std::to_string(bytes.size()) + " of " +
                     std::to_string(size) + " bytes");
  const int version = size == 540 ? 2 : 1;
  if (version == 1) VR_TRY_STATUS(checkDimFields<std::int16_t>(bytes, 40, swapped, path));
  else VR_TRY_STATUS(checkDimFields<std::int64_t>(bytes, 16, swapped, path));
  return version;
}

struct LoadedImage {
  NimPtr nim;
  int version = 1;
  std::string format() const { return version == 2 ? "NIfTI-2" : "NIfTI-1"; }
};

glm::u32vec3 gridDims(const nifti_image& nim) {
  auto d = [&](int a) {
    return static_cast<std::uint32_t>(nim.dim[0] >= a && nim.dim[a] > 0 ? nim.dim[a] : 1);
  };
  return {d(1), d(2), d(3)};
}

// checkHeader has seen positive dims; the grid must also fit the 32-bit VolumeInfo dims.
Status checkGridFits(const nifti_image& nim, const std::string& path) {
  for (int a = 1; a <= 3; ++a) {
    if (nim.dim[a] > 0xFFFFFFFFll)
      return makeError(path + ": NIfTI dim[" + std::to_string(a) + "] is " +
                       std::to_string(nim.dim[a]) + ", more than 32-bit sizes support");
  }
  return Ok{};
}

// Orientation as the file declares it: sform when set, else qform (nifti2 fills qto_xyz from
// the quaternion, or from pixdim alone when qform_code is 0). nifti is row-major, glm columns.
glm::dmat4 physicalFromIndex(const nifti_image& nim) {
  const nifti_dmat44& src = nim.sform_code > 0 ? nim.sto_xyz : nim.qto_xyz;
  glm::dmat4 m(1.0);
  for (int r = 0; r < 4; ++r)
    for (int c = 0; c < 4; ++c) m[c][r] = src.m[r][c];
  return m;
}

double pixdimSpacing(const nifti_image& nim, int a) {
  const double s = std::abs(nim.pixdim[a]);
  return std::isfinite(s) && s > 0.0 ? s : 1.0;
}

// scl_slope 0 means "no scaling" by the NIfTI standard.
detail::StoredToData scaling(const nifti_image& nim) {
  if (nim.scl_slope == 0.0 || !std::isfinite(nim.scl_slope)) return {};
  return {nim.scl_slope, std::isfinite(nim.scl_inter) ? nim.scl_inter : 0.0};
}

template <class T>
Expected<detail::Converted> convertAs(const nifti_image& nim, std::size_t count,
                                      const std::string& what) {
  return detail::convertAll(static_cast<const T*>(nim.data), count, scaling(nim), what);
}

// The project's names for the sample types, as the raw and NRRD readers use them.
std::string typeName(int datatype) {
  switch (datatype) {
    case DT_INT8: return "int8";
    case DT_UINT8: return "uint8";
    case DT_INT16: return "int16";
    case DT_UINT16: return "uint16";
    case DT_INT32: return "int32";
    case DT_UINT32: return "uint32";
    case DT_INT64: return "int64";
    case DT_UINT64: return "uint64";
    case DT_FLOAT32: return "float32";
    case DT_FLOAT64: return "float64";
    default: return nifti_datatype_string(datatype);
  }
}

Expected<detail::Converted> convertByType(const LoadedImage& image, std::size_t count,
                                          const std::string& path) {
  const nifti_image& nim = *image.nim;
  const std::string what = path + ": " + image.format() + " " + typeName(nim.datatype);
  switch (nim.datatype) {
    case DT_INT8: return convertAs<std::int8_t>(nim, count, what);
    case DT_UINT8: return convertAs<std::uint8_t>(nim, count, what);
    case DT_INT16: return convertAs<std::int16_t>(nim, count, what);
    case DT_UINT16: return convertAs<std::uint16_t>(nim, count, what);
    case DT_INT32: return convertAs<std::int32_t>(nim, count, what);
    case DT_UINT32: return convertAs<std::uint32_t>(nim, count, what);
    case DT_INT64: return convertAs<std::int64_t>(nim, count, what);
    case DT_UINT64: return convertAs<std::uint64_t>(nim, count, what);
    case DT_FLOAT32: return convertAs<float>(nim, count, what);
    case DT_FLOAT64: return convertAs<double>(nim, count, what);
    default:
      return makeError(what + " data is not supported (use a scalar integer or float type)");
  }
}

std::string dimsText(glm::u32vec3 d) {
  return std::to_string(d.x) + "x" + std::to_string(d.y) + "x" + std::to_string(d.z);
}

std::string describe(const LoadedImage& image, glm::u32vec3 dims, std::uint64_t volumes,
                     const std::string& path) {
  const nifti_image& nim = *image.nim;
  std::string text = image.format() + " " + typeName(nim.datatype) + " " +
                     dimsText(dims);
  if (volumes > 1) text += " (" + std::to_string(nim.dim[0]) + "-D: using volume 0 of " +
                           std::to_string(volumes) + ")";
  text += nim.sform_code > 0 ? ", sform" : nim.qform_code > 0 ? ", qform" : ", no orientation";
  if (nim.xyz_units != NIFTI_UNITS_UNKNOWN)
    text += std::string(", spacing in ") + nifti_units_string(nim.xyz_units);
  const detail::StoredToData s = scaling(nim);
  if (s.slope != 1.0 || s.inter != 0.0)
    text += ", scl_slope " + std::to_string(s.slope) + " scl_inter " + std::to_string(s.inter);
  return text + " from " + path;
}

Expected<LoadedImage> loadImage(const std::string& path) {
  nifti_set_debug_level(0);  // our own line replaces nifti2's stderr messages
  VR_TRY(const int version, checkHeader(path));
  NimPtr nim(nifti_image_read(path.c_str(), 0));
  if (!nim) return makeError(path + ": nifti2 rejected the NIfTI header (inconsistent fields)");
  VR_TRY_STATUS(checkGridFits(*nim, path));
  if (nifti_image_load(nim.get()) != 0 || !nim->data)
    return makeError(path + ": truncated NIfTI: the header declares " +
                     std::to_string(nim->nvox * nim->nbyper) + " bytes of voxel data from byte " +
                     std::to_string(nim->iname_offset) + " and the file holds fewer");
  return LoadedImage{std::move(nim), version};
}

}  // namespace

Expected<std::unique_ptr<VolumeSource>> openNifti(const std::string& path) {
  VR_TRY(LoadedImage image, loadImage(path));
  const nifti_image* nim = image.nim.get();
  VolumeInfo info;
  info.dims = gridDims(*nim);
  const std::uint64_t volumes = std::uint64_t(nim->nvox) / std::max<std::uint64_t>(1, info.voxelCount());
  VR_TRY(detail::Converted converted, convertByType(image, info.voxelCount(), path));
  for (int a = 0; a < 3; ++a) info.spacing[a] = pixdimSpacing(*nim, a + 1);
  info.physical_from_index = physicalFromIndex(*nim);
  info.mapping = converted.mapping;
  info.description = describe(image, info.dims, volumes, path);
  return std::unique_ptr<VolumeSource>(
      std::make_unique<InMemoryVolume>(std::move(info), std::move(converted.samples)));
}

}  // namespace volroam
