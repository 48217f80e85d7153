// Where volumes come from: a VolumeSource delivers z-slices of internal 16-bit scalars, so the
// brick builder streams any input (raw file, NRRD, NIfTI, procedural generator) slab by slab.
#pragma once

#include <cstdint>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include <glm/mat4x4.hpp>
#include <glm/vec3.hpp>

#include "volume/expected.h"
#include "volume/value_mapping.h"

namespace volroam {

struct VolumeInfo {
  glm::u32vec3 dims{0};           // samples along x (fastest), y, z
  glm::dvec3 spacing{1.0};        // physical size of a voxel (mm unless the file says otherwise)
  // Maps voxel index (i,j,k,1) to physical coordinates: orientation and origin as the file
  // declares them (NRRD space directions/origin, NIfTI sform or qform). Identity*spacing when absent.
  glm::dmat4 physical_from_index{1.0};
  ValueMapping mapping;           // internal -> data units
  std::string description;        // what it is and where it came from, for `inspect`

  std::uint64_t voxelCount() const {
    return std::uint64_t(dims.x) * dims.y * dims.z;
  }
};

class VolumeSource {
 public:
  virtual ~VolumeSource() = default;
  virtual const VolumeInfo& info() const = 0;
  // Reads slices [z0, z0 + count) into out (dims.x * dims.y * count scalars, x fastest).
  virtual Status readSlices(std::uint32_t z0, std::uint32_t count, Scalar* out) = 0;
};

// A whole volume in memory: what the NRRD/NIfTI readers produce and what tests build by hand.
class InMemoryVolume final : public VolumeSource {
 public:
  InMemoryVolume(VolumeInfo info, std::vector<Scalar> samples);
  const VolumeInfo& info() const override { return info_; }
  Status readSlices(std::uint32_t z0, std::uint32_t count, Scalar* out) override;
  const std::vector<Scalar>& samples() const { return samples_; }
  Scalar at(std::uint32_t x, std::uint32_t y, std::uint32_t z) const {
    return samples_[(std::size_t(z) * info_.dims.y + y) * info_.dims.x + x];
  }

 private:
  VolumeInfo info_;
  std::vector<Scalar> samples_;
};

enum class RawType { UInt8, UInt16, Int16, Float32 };
enum class Endian { Little, Big };

struct RawOptions {
  std::optional<glm::u32vec3> dims;  // required for raw input
  RawType type = RawType::UInt16;
  Endian endian = Endian::Little;
  glm::dvec3 spacing{1.0};
  std::uint64_t header_bytes = 0;    // bytes to skip at the start of the file
};

// Opens INPUT: a procedural spec (see procedural.h: "angio:256", "head:512:7", ...), a NRRD
// (.nrrd/.nhdr), a NIfTI-1/2 (.nii/.nii.gz), or raw bytes (any other name, with RawOptions.dims).
Expected<std::unique_ptr<VolumeSource>> openVolume(const std::string& input,
                                                   const RawOptions& raw = {});

// Reads a whole source into memory (small volumes, tests).
Expected<std::unique_ptr<InMemoryVolume>> readAll(VolumeSource& source);

}  // namespace volroam
