// Raw volumes: headerless samples streamed from the file slab by slab with pread, so a raw input
// of any size costs only the slices asked for (plus one min/max pass for float32).
#include <fcntl.h>
#include <sys/stat.h>
#include <unistd.h>

#include <algorithm>
#include <array>
#include <bit>
#include <cerrno>
#include <cstring>
#include <utility>
#include <vector>

#include "volume/readers.h"
#include "volume/file_io.h"
#include "volume/readers_convert.h"

namespace volroam {
namespace {

constexpr std::uint64_t kChunkBytes = 8u << 20;  // bounds the staging buffer per read

std::size_t typeSize(RawType type) {
  switch (type) {
    case RawType::UInt8: return 1;
    case RawType::UInt16: return 2;
    case RawType::Int16: return 2;
    case RawType::Float32: return 4;
  }
  return 0;
}

const char* typeName(RawType type) {
  switch (type) {
    case RawType::UInt8: return "uint8";
    case RawType::UInt16: return "uint16";
    case RawType::Int16: return "int16";
    case RawType::Float32: return "float32";
  }
  return "?";
}

std::string dimsText(glm::u32vec3 d) {
  return std::to_string(d.x) + "x" + std::to_string(d.y) + "x" + std::to_string(d.z);
}

// One owner of the file descriptor; the source keeps it open for its lifetime.
class FileDescriptor {
 public:
  explicit FileDescriptor(int fd) : fd_(fd) {}
  FileDescriptor(FileDescriptor&& other) noexcept : fd_(std::exchange(other.fd_, -1)) {}
  FileDescriptor& operator=(FileDescriptor&&) = delete;
  FileDescriptor(const FileDescriptor&) = delete;
  FileDescriptor& operator=(const FileDescriptor&) = delete;
  ~FileDescriptor() {
    if (fd_ >= 0) ::close(fd_);
  }
  int get() const { return fd_; }

 private:
  int fd_;
};

// Reads exactly size bytes at offset, naming the file in the error.
Status readExactly(int fd, std::uint64_t offset, std::byte* out, std::size_t size,
                   const std::string& path) {
  auto status = volroam::readExactly(fd, out, size, offset);
  if (!status) return makeError(path + ": " + status.error().message + " (was it truncated after opening?)");
  return Ok{};
}

template <class T>
T loadSample(const std::byte* bytes, bool swap) {
  std::array<std::byte, sizeof(T)> raw;
  std::memcpy(raw.data(), bytes, sizeof(T));  // memcpy: the buffer has no alignment guarantee
  if (swap) std::reverse(raw.begin(), raw.end());
  return std::bit_cast<T>(raw);
}

template <class T>
void decode(const std::byte* bytes, std::size_t n, bool swap, std::vector<T>& out) {
  out.resize(n);
  for (std::size_t i = 0; i < n; ++i) out[i] = loadSample<T>(bytes + i * sizeof(T), swap);
}

class RawSource final : public VolumeSource {
 public:
  RawSource(std::string path, FileDescriptor fd, const RawOptions& options, VolumeInfo info)
      : path_(std::move(path)), fd_(std::move(fd)), options_(options), info_(std::move(info)) {}

  const VolumeInfo& info() const override { return info_; }

  Status readSlices(std::uint32_t z0, std::uint32_t count, Scalar* out) override {
    VR_CHECK(std::uint64_t(z0) + count <= info_.dims.z, "readSlices beyond the volume");
    const std::uint64_t per_chunk = slicesPerChunk();
    for (std::uint32_t z = z0; z < z0 + count;) {
      const auto n = static_cast<std::uint32_t>(std::min<std::uint64_t>(per_chunk, z0 + count - z));
      VR_TRY_STATUS(readChunk(z, n, out + sliceSamples() * (z - z0)));
      z += n;
    }
    return Ok{};
  }

  // The float32 policy needs the data range before the first slice is mapped.
  Status scanFloatRange() {
    detail::DataRange range;
    std::vector<float> floats;
    const std::uint64_t per_chunk = slicesPerChunk();
    for (std::uint32_t z = 0; z < info_.dims.z;) {
      const auto n = static_cast<std::uint32_t>(std::min<std::uint64_t>(per_chunk, info_.dims.z - z));
      VR_TRY_STATUS(loadBytes(z, n));
      decode(bytes_.data(), sliceSamples() * n, swap(), floats);
      detail::extendRange(range, floats.data(), floats.size(), {}, sliceSamples() * z);
      z += n;
    }
    if (!range.finite())
      return makeError(path_ + ": float32 sample " + std::to_string(range.non_finite_at) +
                       " is NaN or infinite; only finite values are supported");
    setMapping(detail::mappingFor<float>(range, {}));
    return Ok{};
  }

  void setMapping(const detail::SampleMapping& m) {
    sample_mapping_ = m;
    info_.mapping = m.mapping;
  }

 private:
  std::size_t sliceSamples() const { return std::size_t(info_.dims.x) * info_.dims.y; }
  std::uint64_t sliceBytes() const { return sliceSamples() * typeSize(options_.type); }
  std::uint64_t slicesPerChunk() const { return std::max<std::uint64_t>(1, kChunkBytes / sliceBytes()); }
  bool swap() const {
    const bool file_little = options_.endian == Endian::Little;
    return file_little != (std::endian::native == std::endian::little);
  }

  Status loadBytes(std::uint32_t z, std::uint32_t n) {
    bytes_.resize(sliceBytes() * n);
    return readExactly(fd_.get(), options_.header_bytes + sliceBytes() * z, bytes_.data(),
                       bytes_.size(), path_);
  }

  template <class T>
  void convertChunk(std::size_t n, Scalar* out) {
    std::vector<T> typed;
    decode(bytes_.data(), n, swap(), typed);
    detail::convertSamples(typed.data(), n, sample_mapping_, {}, out);
  }

  Status readChunk(std::uint32_t z, std::uint32_t n, Scalar* out) {
    VR_TRY_STATUS(loadBytes(z, n));
    const std::size_t samples = sliceSamples() * n;
    switch (options_.type) {
      case RawType::UInt8: convertChunk<std::uint8_t>(samples, out); break;
      case RawType::UInt16: convertChunk<std::uint16_t>(samples, out); break;
      case RawType::Int16: convertChunk<std::int16_t>(samples, out); break;
      case RawType::Float32: convertChunk<float>(samples, out); break;
    }
    return Ok{};
  }

  std::string path_;
  FileDescriptor fd_;
  RawOptions options_;
  VolumeInfo info_;
  detail::SampleMapping sample_mapping_;
  std::vector<std::byte> bytes_;  // staging for one chunk, reused between reads
};

VolumeInfo rawInfo(const std::string& path, const RawOptions& options) {
  VolumeInfo info;
  info.dims = *options.dims;
  info.spacing = options.spacing;
  info.physical_from_index = glm::dmat4(1.0);
  for (int a = 0; a < 3; ++a) info.physical_from_index[a][a] = options.spacing[a];
  info.description = std::string("raw ") + typeName(options.type) +
                     (options.endian == Endian::Little ? " little-endian " : " big-endian ") +
                     dimsText(info.dims) + " from " + path;
  return info;
}

Status checkOptions(const std::string& path, const RawOptions& options) {
  if (!options.dims) return makeError(path + ": raw input needs dims (--dims X,Y,Z)");
  const glm::u32vec3 d = *options.dims;
  if (d.x == 0 || d.y == 0 || d.z == 0)
    return makeError(path + ": raw dims " + dimsText(d) + " must all be positive");
  // The byte count must fit off_t (checked in double: the exact product may overflow 64 bits).
  const double bytes = double(d.x) * d.y * d.z * double(typeSize(options.type)) +
                       double(options.header_bytes);
  if (bytes >= 0x1p62)
    return makeError(path + ": raw dims " + dimsText(d) + " of " + typeName(options.type) +
                     " are too large for a file");
  for (int a = 0; a < 3; ++a) {
    if (!(options.spacing[a] > 0.0) || !std::isfinite(options.spacing[a]))
      return makeError(path + ": raw spacing must be positive and finite");
  }
  return Ok{};
}

Status checkSize(const std::string& path, int fd, const RawOptions& options) {
  struct stat st {};
  if (::fstat(fd, &st) != 0) return makeError(path + ": cannot stat: " + std::strerror(errno));
  if (!S_ISREG(st.st_mode)) return makeError(path + ": not a regular file");
  const glm::u32vec3 d = *options.dims;
  const std::uint64_t expected = options.header_bytes +
      std::uint64_t(d.x) * d.y * d.z * typeSize(options.type);
  const auto actual = static_cast<std::uint64_t>(st.st_size);
  if (actual == expected) return Ok{};
  return makeError(path + ": raw file is " + std::to_string(actual) + " bytes but dims " +
                   dimsText(d) + " of " + typeName(options.type) + " with " +
                   std::to_string(options.header_bytes) + " header bytes need " +
                   std::to_string(expected) + " bytes" +
                   (actual < expected ? " (truncated file or wrong dims/type?)" : " (wrong dims/type?)"));
}

}  // namespace

Expected<std::unique_ptr<VolumeSource>> openRaw(const std::string& path, const RawOptions& options) {
  VR_TRY_STATUS(checkOptions(path, options));
  FileDescriptor fd(::open(path.c_str(), O_RDONLY | O_CLOEXEC));
  if (fd.get() < 0) return makeError(path + ": cannot open: " + std::strerror(errno));
  VR_TRY_STATUS(checkSize(path, fd.get(), options));
  auto source = std::make_unique<RawSource>(path, std::move(fd), options, rawInfo(path, options));
  switch (options.type) {
    case RawType::UInt8: source->setMapping(detail::mappingFor<std::uint8_t>({}, {})); break;
    case RawType::UInt16: source->setMapping(detail::mappingFor<std::uint16_t>({}, {})); break;
    case RawType::Int16: source->setMapping(detail::mappingFor<std::int16_t>({}, {})); break;
    case RawType::Float32: VR_TRY_STATUS(source->scanFloatRange()); break;
  }
  return std::unique_ptr<VolumeSource>(std::move(source));
}

}  // namespace volroam
