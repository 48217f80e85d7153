#include "volume/volume_source.h"

#include <algorithm>
#include <cstring>

#include "volume/procedural.h"
#include "volume/readers.h"

namespace volroam {
namespace {

bool endsWith(const std::string& s, const std::string& suffix) {
  return s.size() >= suffix.size() && std::equal(suffix.rbegin(), suffix.rend(), s.rbegin(),
      [](char a, char b) { return std::tolower(static_cast<unsigned char>(a)) == b; });
}

}  // namespace

InMemoryVolume::InMemoryVolume(VolumeInfo info, std::vector<Scalar> samples)
    : info_(std::move(info)), samples_(std::move(samples)) {
  VR_CHECK(samples_.size() == info_.voxelCount(), "InMemoryVolume: sample count != dims");
}

Status InMemoryVolume::readSlices(std::uint32_t z0, std::uint32_t count, Scalar* out) {
  VR_CHECK(std::uint64_t(z0) + count <= info_.dims.z, "readSlices beyond the volume");
  const std::size_t slice = std::size_t(info_.dims.x) * info_.dims.y;
  std::memcpy(out, samples_.data() + slice * z0, slice * count * sizeof(Scalar));
  return Ok{};
}

Expected<std::unique_ptr<VolumeSource>> openVolume(const std::string& input,
                                                   const RawOptions& raw) {
  if (isProceduralSpec(input)) {
    VR_TRY(ProceduralSpec spec, parseProceduralSpec(input));
    return makeProcedural(spec);
  }
  if (endsWith(input, ".nrrd") || endsWith(input, ".nhdr")) return openNrrd(input);
  if (endsWith(input, ".nii") || endsWith(input, ".nii.gz")) return openNifti(input);
  if (!raw.dims)
    return makeError(input + ": not a known volume format (.nrrd, .nhdr, .nii, .nii.gz or a "
                     "generator name); for raw data give --dims X,Y,Z and --type");
  return openRaw(input, raw);
}

Expected<std::unique_ptr<InMemoryVolume>> readAll(VolumeSource& source) {
  const VolumeInfo& info = source.info();
  std::vector<Scalar> samples(info.voxelCount());
  if (info.dims.z > 0) VR_TRY_STATUS(source.readSlices(0, info.dims.z, samples.data()));
  return std::make_unique<InMemoryVolume>(info, std::move(samples));
}

}  // namespace volroam
