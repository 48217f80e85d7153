// File format readers behind openVolume(): raw (streamed slab by slab), NRRD through Teem and
// NIfTI-1/2 through nifti2 (read whole). Each returns one clear error line on bad input.
#pragma once

#include <memory>
#include <string>

#include "volume/volume_source.h"

namespace volroam {

// Streams slices on demand; the file size must be header_bytes + dims * type size exactly.
// uint8/uint16 map as identity, int16 with offset -32768, float32 over its range (one pre-pass).
Expected<std::unique_ptr<VolumeSource>> openRaw(const std::string& path, const RawOptions& options);
// 3-D only. Same policy as raw for uint8/uint16/int16; other integers whose range spans at most
// 65535 keep unit steps (offset at their minimum); wider integers and floats spread their range.
Expected<std::unique_ptr<VolumeSource>> openNrrd(const std::string& path);
// scl_slope/scl_inter applied (slope 0 = none); sform, else qform, as physical_from_index.
// 4-D and higher: volume 0 is read, and info.description says "4-D: using volume 0 of T".
Expected<std::unique_ptr<VolumeSource>> openNifti(const std::string& path);

}  // namespace volroam
