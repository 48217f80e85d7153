// The pre-integration table file (layout in preintegration.h): written to a temporary name and
// renamed; read back with every header field, the size and the CRC-32 checked.
#include <bit>
#include <cmath>
#include <cstring>
#include <fstream>
#include <system_error>

#include <zlib.h>

#include "volume/preintegration.h"

namespace volroam {
namespace {

static_assert(std::endian::native == std::endian::little, "the table file is little-endian");

constexpr char kMagic[8] = {'V', 'R', 'P', 'R', 'E', 'I', 'N', 'T'};
constexpr std::uint32_t kVersion = 1;
constexpr std::size_t kFixedHeader = 40;

template <class T>
void put(std::string& out, const T& v) {
  char bytes[sizeof(T)];
  std::memcpy(bytes, &v, sizeof(T));
  out.append(bytes, sizeof(T));
}

template <class T>
T get(const std::string& in, std::size_t offset) {
  T v;
  std::memcpy(&v, in.data() + offset, sizeof(T));
  return v;
}

std::uint32_t crc(const char* data, std::size_t size) {
  uLong c = crc32_z(0L, Z_NULL, 0);
  c = crc32_z(c, reinterpret_cast<const Bytef*>(data), size);
  return static_cast<std::uint32_t>(c);
}

}  // namespace

Status writePreintTable(const PreintTable& table, const std::filesystem::path& path) {
  std::string bytes(kMagic, sizeof(kMagic));
  put(bytes, kVersion);
  put(bytes, static_cast<std::uint32_t>(table.n()));
  put(bytes, static_cast<std::uint32_t>(table.layout()));
  put(bytes, static_cast<std::uint32_t>(table.slices()));
  put(bytes, table.sMin());
  put(bytes, table.sMax());
  for (double h : table.h()) put(bytes, h);
  const auto& data = table.data();
  bytes.append(reinterpret_cast<const char*>(data.data()), data.size() * sizeof(float));
  put(bytes, crc(bytes.data(), bytes.size()));

  std::filesystem::path tmp = path;
  tmp += ".tmp";
  {
    std::ofstream out(tmp, std::ios::binary | std::ios::trunc);
    if (!out) return makeError(tmp.string() + ": cannot create file");
    out.write(bytes.data(), static_cast<std::streamsize>(bytes.size()));
    out.close();
    if (!out) return makeError(tmp.string() + ": write failed (disk full?)");
  }
  std::error_code ec;
  std::filesystem::rename(tmp, path, ec);
  if (ec) {
    std::filesystem::remove(tmp, ec);
    return makeError(path.string() + ": cannot rename the temporary file into place");
  }
  return Ok{};
}

Expected<PreintTable> readPreintTable(const std::filesystem::path& path) {
  const std::string where = path.string() + ": pre-integration table: ";
  std::ifstream in(path, std::ios::binary);
  if (!in) return makeError(where + "cannot open file");
  std::string bytes((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  if (bytes.size() < kFixedHeader + 4) return makeError(where + "truncated header");
  if (std::memcmp(bytes.data(), kMagic, sizeof(kMagic)) != 0) return makeError(where + "bad magic (not a VRPREINT file)");
  const auto version = get<std::uint32_t>(bytes, 8);
  if (version != kVersion)
    return makeError(where + "unsupported version " + std::to_string(version) + " (expected 1)");
  const auto n = get<std::uint32_t>(bytes, 12);
  const auto layout = get<std::uint32_t>(bytes, 16);
  const auto slices = get<std::uint32_t>(bytes, 20);
  const auto s_min = get<double>(bytes, 24), s_max = get<double>(bytes, 32);
  if (n < 2 || n > 65536) return makeError(where + "n = " + std::to_string(n) + " is outside [2, 65536]");
  if (layout > 2) return makeError(where + "unknown layout " + std::to_string(layout));
  if (slices < 1 || slices > 1024 || (layout == 0 && slices != 1))
    return makeError(where + "slice count " + std::to_string(slices) + " does not fit the layout");
  if (!std::isfinite(s_min) || !std::isfinite(s_max) || !(s_min < s_max))
    return makeError(where + "bad value range");
  const std::size_t entries = static_cast<std::size_t>(slices) * n * n * 4;
  const std::size_t expected = kFixedHeader + 8 * static_cast<std::size_t>(slices) + entries * sizeof(float) + 4;
  if (bytes.size() < expected) return makeError(where + "truncated (" + std::to_string(bytes.size()) +
                                                " bytes, expected " + std::to_string(expected) + ")");
  if (bytes.size() > expected) return makeError(where + "trailing bytes after the checksum");
  const auto stored = get<std::uint32_t>(bytes, expected - 4);
  if (stored != crc(bytes.data(), expected - 4)) return makeError(where + "checksum mismatch (corrupted file)");
  std::vector<double> h(slices);
  for (std::uint32_t j = 0; j < slices; ++j) {
    h[j] = get<double>(bytes, kFixedHeader + 8 * j);
    if (!(h[j] > 0.0) || !std::isfinite(h[j]) || (j > 0 && !(h[j] > h[j - 1])))
      return makeError(where + "slice steps must be positive and increasing");
  }
  PreintTable table(static_cast<int>(n), s_min, s_max, static_cast<PreintLayout>(layout), std::move(h));
  std::memcpy(table.data().data(), bytes.data() + kFixedHeader + 8 * slices, entries * sizeof(float));
  return table;
}

}  // namespace volroam
