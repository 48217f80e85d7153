// File format readers behind openVolume(): raw (streamed slab by slab), NRRD through Teem and
// NIfTI-1/2 through nifti2 (read whole). Each returns one clear error line on bad input.
#pragma once

#include <memory>
#include <string>

#include "volume/volume_source.h"

namespace volroam {

Expected<std::unique_ptr<VolumeSource>> openRaw(const std::string& path, const RawOptions& options);
Expected<std::unique_ptr<VolumeSource>> openNrrd(const std::string& path);
Expected<std::unique_ptr<VolumeSource>> openNifti(const std::string& path);

}  // namespace volroam
