// Format readers on files the tests write themselves (known voxel values in, same values out,
// scaling and orientation kept), on the real scans in ../shared/data/real, and on bad input.
#include <gtest/gtest.h>
#include <zlib.h>

#include <bit>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <vector>

#include "tests/test_support.h"
#include "volume/readers.h"

namespace volroam {
namespace {

using test::ScratchDir;

// ---- byte writers -------------------------------------------------------------------------

template <class T>
void put(std::string& out, T value, Endian endian = Endian::Little) {
  char bytes[sizeof(T)];
  std::memcpy(bytes, &value, sizeof(T));
  if ((endian == Endian::Little) != (std::endian::native == std::endian::little))
    std::reverse(bytes, bytes + sizeof(T));
  out.append(bytes, sizeof(T));
}

template <class T>
std::string encode(const std::vector<T>& values, Endian endian = Endian::Little) {
  std::string out;
  for (T v : values) put(out, v, endian);
  return out;
}

template <class T>
void putAt(std::string& buf, std::size_t offset, T value) {
  std::memcpy(buf.data() + offset, &value, sizeof(T));  // headers are written little-endian
}

// One gzip member (zlib window bits 15 + 16 selects the gzip wrapper).
std::string gzipBytes(const std::string& bytes) {
  z_stream z{};
  EXPECT_EQ(deflateInit2(&z, 6, Z_DEFLATED, 15 + 16, 8, Z_DEFAULT_STRATEGY), Z_OK);
  std::string out(deflateBound(&z, bytes.size()), '\0');
  z.next_in = reinterpret_cast<Bytef*>(const_cast<char*>(bytes.data()));
  z.avail_in = static_cast<uInt>(bytes.size());
  z.next_out = reinterpret_cast<Bytef*>(out.data());
  z.avail_out = static_cast<uInt>(out.size());
  EXPECT_EQ(deflate(&z, Z_FINISH), Z_STREAM_END);
  out.resize(z.total_out);
  deflateEnd(&z);
  return out;
}

void writeGzip(const std::filesystem::path& path, const std::string& bytes) {
  test::writeFile(path, gzipBytes(bytes));
}

std::vector<Scalar> readAllSamples(VolumeSource& source) {
  auto all = readAll(source);
  EXPECT_TRUE(all.ok()) << (all.ok() ? "" : all.error().message);
  return all.ok() ? all.value()->samples() : std::vector<Scalar>{};
}

// The data value each internal sample stands for.
std::vector<double> dataValues(VolumeSource& source) {
  std::vector<double> out;
  for (Scalar s : readAllSamples(source)) out.push_back(source.info().mapping.toData(s));
  return out;
}

// An error that names the file and says what is wrong.
template <class T>
void expectError(const Expected<T>& result, const std::filesystem::path& path,
                 const std::string& problem) {
  ASSERT_FALSE(result.ok()) << "expected an error for " << path;
  const std::string& message = result.error().message;
  EXPECT_NE(message.find(path.string()), std::string::npos) << message;
  EXPECT_NE(message.find(problem), std::string::npos) << "missing '" << problem << "' in: " << message;
  EXPECT_EQ(message.find('\n'), std::string::npos) << "not one line: " << message;
}

void expectMatrixNear(const glm::dmat4& actual, const glm::dmat4& expected, double tolerance) {
  for (int c = 0; c < 4; ++c)
    for (int r = 0; r < 4; ++r)
      EXPECT_NEAR(actual[c][r], expected[c][r], tolerance) << "column " << c << " row " << r;
}

RawOptions rawOptions(glm::u32vec3 dims, RawType type, Endian endian = Endian::Little) {
  RawOptions o;
  o.dims = dims;
  o.type = type;
  o.endian = endian;
  return o;
}

// ---- raw ----------------------------------------------------------------------------------

class RawEndian : public ::testing::TestWithParam<Endian> {};

// Unsigned types map to samples unchanged (offset 0, scale 1).
template <class T>
void expectIdentity(const char* name, const std::vector<T>& v, glm::u32vec3 dims, RawType type, Endian endian) {
  ScratchDir dir(name);
  test::writeFile(dir / "v.raw", encode(v, endian));
  auto src = openRaw((dir / "v.raw").string(), rawOptions(dims, type, endian));
  ASSERT_TRUE(src.ok()) << src.error().message;
  EXPECT_EQ((*src)->info().mapping.offset, 0.0);
  EXPECT_EQ((*src)->info().mapping.scale, 1.0);
  const auto samples = readAllSamples(**src);
  ASSERT_EQ(samples.size(), v.size());
  for (std::size_t i = 0; i < v.size(); ++i) EXPECT_EQ(samples[i], v[i]) << i;
}

TEST_P(RawEndian, UInt8IsIdentity) {
  expectIdentity<std::uint8_t>("raw-u8", {0, 1, 2, 3, 100, 200, 254, 255, 7, 8, 9, 10}, {3, 2, 2}, RawType::UInt8,
                               GetParam());
}

TEST_P(RawEndian, UInt16IsIdentity) {
  expectIdentity<std::uint16_t>("raw-u16", {0, 1, 256, 258, 4095, 65535, 40000, 12345}, {2, 2, 2}, RawType::UInt16,
                                GetParam());
}

TEST_P(RawEndian, Int16IsOffsetByHalfRange) {
  ScratchDir dir("raw-s16");
  const std::vector<std::int16_t> v{-32768, -1024, -1, 0, 1, 1000, 32767, 5};
  test::writeFile(dir / "v.raw", encode(v, GetParam()));
  auto src = openRaw((dir / "v.raw").string(), rawOptions({2, 2, 2}, RawType::Int16, GetParam()));
  ASSERT_TRUE(src.ok()) << src.error().message;
  EXPECT_EQ((*src)->info().mapping.offset, -32768.0);
  EXPECT_EQ((*src)->info().mapping.scale, 1.0);
  const auto data = dataValues(**src);
  ASSERT_EQ(data.size(), v.size());
  for (std::size_t i = 0; i < v.size(); ++i) EXPECT_EQ(data[i], v[i]) << i;
  EXPECT_EQ(readAllSamples(**src)[0], 0);  // -32768 is internal 0
}

TEST_P(RawEndian, Float32MapsItsRange) {
  ScratchDir dir("raw-f32");
  const std::vector<float> v{-2.5f, 0.0f, 0.125f, 1.0f, 3.75f, 10.0f, -1.0f, 7.5f};
  test::writeFile(dir / "v.raw", encode(v, GetParam()));
  auto src = openRaw((dir / "v.raw").string(), rawOptions({2, 2, 2}, RawType::Float32, GetParam()));
  ASSERT_TRUE(src.ok()) << src.error().message;
  const ValueMapping& m = (*src)->info().mapping;
  EXPECT_DOUBLE_EQ(m.offset, -2.5);
  EXPECT_DOUBLE_EQ(m.scale, 12.5 / kInternalMax);
  const auto samples = readAllSamples(**src);
  ASSERT_EQ(samples.size(), v.size());
  EXPECT_EQ(samples[0], 0);       // the minimum
  EXPECT_EQ(samples[5], 65535);   // the maximum
  for (std::size_t i = 0; i < v.size(); ++i)
    EXPECT_NEAR(m.toData(samples[i]), v[i], m.scale / 2 + 1e-12) << i;
}

INSTANTIATE_TEST_SUITE_P(Endians, RawEndian, ::testing::Values(Endian::Little, Endian::Big),
                         [](const auto& p) { return p.param == Endian::Little ? "Little" : "Big"; });

TEST(RawReader, InfoSpacingHeaderAndDescription) {
  ScratchDir dir("raw-info");
  const std::vector<std::uint16_t> v{10, 11, 12, 13, 14, 15};
  test::writeFile(dir / "v.raw", std::string(16, 'H') + encode(v));
  RawOptions o = rawOptions({1, 2, 3}, RawType::UInt16);
  o.spacing = {0.5, 0.75, 2.0};
  o.header_bytes = 16;
  auto src = openRaw((dir / "v.raw").string(), o);
  ASSERT_TRUE(src.ok()) << src.error().message;
  const VolumeInfo& info = (*src)->info();
  EXPECT_EQ(info.dims, glm::u32vec3(1, 2, 3));
  EXPECT_EQ(info.spacing, glm::dvec3(0.5, 0.75, 2.0));
  glm::dmat4 expected(1.0);
  expected[0][0] = 0.5;
  expected[1][1] = 0.75;
  expected[2][2] = 2.0;
  expectMatrixNear(info.physical_from_index, expected, 0.0);
  EXPECT_NE(info.description.find("raw uint16"), std::string::npos) << info.description;
  const auto samples = readAllSamples(**src);
  EXPECT_EQ(samples, std::vector<Scalar>(v.begin(), v.end()));
}

TEST(RawReader, ReadsSlicesOnDemand) {
  ScratchDir dir("raw-stream");
  std::vector<std::uint16_t> v(4 * 3 * 5);
  for (std::size_t i = 0; i < v.size(); ++i) v[i] = static_cast<std::uint16_t>(i * 7);
  test::writeFile(dir / "v.raw", encode(v));
  auto src = openRaw((dir / "v.raw").string(), rawOptions({4, 3, 5}, RawType::UInt16));
  ASSERT_TRUE(src.ok()) << src.error().message;
  std::vector<Scalar> two(4 * 3 * 2);
  ASSERT_TRUE((*src)->readSlices(2, 2, two.data()).ok());
  for (std::size_t i = 0; i < two.size(); ++i) EXPECT_EQ(two[i], v[2 * 12 + i]) << i;
  // The file is read at readSlices time, not at open: shrinking it afterwards shows up there.
  std::filesystem::resize_file(dir / "v.raw", 3 * 12 * 2);
  std::vector<Scalar> last(12);
  EXPECT_TRUE((*src)->readSlices(0, 1, last.data()).ok());
  expectError((*src)->readSlices(4, 1, last.data()), dir / "v.raw", "file ended");
}

// The real MR head's raw data, with the dims and type its MetaImage header states.
TEST(RawReader, RealHeadMRVolume) {
  const auto real = test::realDataDir();
  if (real.empty()) GTEST_SKIP() << "../shared/data/real is absent";
  const auto path = real / "vtk-data" / "HeadMRVolume.raw";
  RawOptions o = rawOptions({48, 62, 42}, RawType::UInt8);
  o.spacing = glm::dvec3(4.0);
  auto src = openRaw(path.string(), o);
  ASSERT_TRUE(src.ok()) << src.error().message;
  const auto samples = readAllSamples(**src);
  std::ifstream in(path, std::ios::binary);
  std::vector<unsigned char> bytes(48 * 62 * 42);
  in.read(reinterpret_cast<char*>(bytes.data()), std::streamsize(bytes.size()));
  ASSERT_TRUE(in);
  EXPECT_EQ(samples, std::vector<Scalar>(bytes.begin(), bytes.end()));
  EXPECT_NE(*std::max_element(samples.begin(), samples.end()), 0);
  // The wrong type for the same file is a size mismatch, not garbage.
  expectError(openRaw(path.string(), rawOptions({48, 62, 42}, RawType::UInt16)), path,
              "raw file is 124992 bytes");
}

TEST(RawReader, TruncatedFileNamesExpectedAndActualSize) {
  ScratchDir dir("raw-trunc");
  test::writeFile(dir / "t.raw", std::string(100, '\0'));
  auto src = openRaw((dir / "t.raw").string(), rawOptions({4, 4, 4}, RawType::UInt16));
  expectError(src, dir / "t.raw", "raw file is 100 bytes");
  expectError(src, dir / "t.raw", "need 128 bytes");
  expectError(src, dir / "t.raw", "truncated");
}

TEST(RawReader, DimsNotMatchingFileSize) {
  ScratchDir dir("raw-dims");
  test::writeFile(dir / "d.raw", std::string(4 * 4 * 5, '\0'));
  auto src = openRaw((dir / "d.raw").string(), rawOptions({4, 4, 4}, RawType::UInt8));
  expectError(src, dir / "d.raw", "raw file is 80 bytes but dims 4x4x4 of uint8");
  expectError(src, dir / "d.raw", "need 64 bytes");
}

TEST(RawReader, HeaderBytesCountTowardsTheSize) {
  ScratchDir dir("raw-hdr");
  test::writeFile(dir / "h.raw", std::string(64, '\0'));
  RawOptions o = rawOptions({4, 4, 4}, RawType::UInt8);
  o.header_bytes = 8;
  expectError(openRaw((dir / "h.raw").string(), o), dir / "h.raw", "need 72 bytes");
}

TEST(RawReader, NonFiniteFloatIsAnError) {
  ScratchDir dir("raw-nan");
  const std::vector<float> v{0.0f, 1.0f, std::nanf(""), 2.0f, 1.0f, 1.0f, 1.0f, 1.0f};
  test::writeFile(dir / "n.raw", encode(v));
  expectError(openRaw((dir / "n.raw").string(), rawOptions({2, 2, 2}, RawType::Float32)),
              dir / "n.raw", "sample 2 is NaN or infinite");
  const std::vector<float> w{0.0f, 1.0f, 1.0f, 2.0f, 1.0f, 1.0f, 1.0f, INFINITY};
  test::writeFile(dir / "i.raw", encode(w));
  expectError(openRaw((dir / "i.raw").string(), rawOptions({2, 2, 2}, RawType::Float32)),
              dir / "i.raw", "sample 7 is NaN or infinite");
}

TEST(RawReader, MissingFileAndBadOptions) {
  ScratchDir dir("raw-missing");
  expectError(openRaw((dir / "none.raw").string(), rawOptions({2, 2, 2}, RawType::UInt8)),
              dir / "none.raw", "cannot open");
  RawOptions no_dims;
  test::writeFile(dir / "x.raw", std::string(8, '\0'));
  expectError(openRaw((dir / "x.raw").string(), no_dims), dir / "x.raw", "needs dims");
  expectError(openRaw((dir / "x.raw").string(), rawOptions({2, 0, 2}, RawType::UInt8)),
              dir / "x.raw", "must all be positive");
  expectError(openRaw((dir / "x.raw").string(),
                      rawOptions({0xFFFFFFFFu, 0xFFFFFFFFu, 0xFFFFFFFFu}, RawType::Float32)),
              dir / "x.raw", "too large");
}

// ---- NRRD ---------------------------------------------------------------------------------

std::string nrrdHeader(const std::string& type, const std::string& encoding,
                       const std::string& sizes = "3 2 2", const std::string& extra = "") {
  return "NRRD0004\ndimension: " + std::to_string(std::count(sizes.begin(), sizes.end(), ' ') + 1) +
         "\nsizes: " + sizes + "\ntype: " + type + "\nencoding: " + encoding +
         "\nendian: little\n" + extra;
}

const std::vector<std::int16_t> kShorts{-1000, -1, 0, 1, 2, 300, 400, 32767, -32768, 5, 6, 7};

TEST(NrrdReader, AttachedRawShort) {
  ScratchDir dir("nrrd-raw");
  test::writeFile(dir / "a.nrrd",
                  nrrdHeader("short", "raw", "3 2 2", "spacings: 0.5 0.25 2\n") + "\n" + encode(kShorts));
  auto src = openNrrd((dir / "a.nrrd").string());
  ASSERT_TRUE(src.ok()) << src.error().message;
  const VolumeInfo& info = (*src)->info();
  EXPECT_EQ(info.dims, glm::u32vec3(3, 2, 2));
  EXPECT_EQ(info.spacing, glm::dvec3(0.5, 0.25, 2.0));
  EXPECT_EQ(info.mapping.offset, -32768.0);
  EXPECT_EQ(info.mapping.scale, 1.0);
  EXPECT_NE(info.description.find("NRRD int16 raw"), std::string::npos) << info.description;
  const auto data = dataValues(**src);
  EXPECT_EQ(data, std::vector<double>(kShorts.begin(), kShorts.end()));
}

TEST(NrrdReader, AttachedGzip) {
  ScratchDir dir("nrrd-gz");
  // An attached gzip NRRD is the text header followed by one gzip stream of the data.
  const std::string header = nrrdHeader("short", "gzip") + "\n";
  test::writeFile(dir / "g.nrrd", header + gzipBytes(encode(kShorts)));
  auto src = openNrrd((dir / "g.nrrd").string());
  ASSERT_TRUE(src.ok()) << src.error().message;
  EXPECT_NE((*src)->info().description.find("gzip"), std::string::npos);
  EXPECT_EQ(dataValues(**src), std::vector<double>(kShorts.begin(), kShorts.end()));
}

TEST(NrrdReader, DetachedWithSpaceDirectionsAndOrigin) {
  ScratchDir dir("nrrd-detached");
  const std::vector<std::uint16_t> v{1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 65535};
  test::writeFile(dir / "d.raw", encode(v));
  test::writeFile(dir / "d.nhdr",
                  nrrdHeader("ushort", "raw", "3 2 2",
                             "space: right-anterior-superior\n"
                             "space directions: (0,2,0) (-3,0,0) (0,0,4)\n"
                             "space origin: (10,20,30)\ndata file: d.raw\n"));
  auto src = openNrrd((dir / "d.nhdr").string());
  ASSERT_TRUE(src.ok()) << src.error().message;
  const VolumeInfo& info = (*src)->info();
  EXPECT_EQ(info.spacing, glm::dvec3(2.0, 3.0, 4.0));
  glm::dmat4 expected(0.0);
  expected[0] = {0, 2, 0, 0};
  expected[1] = {-3, 0, 0, 0};
  expected[2] = {0, 0, 4, 0};
  expected[3] = {10, 20, 30, 1};
  expectMatrixNear(info.physical_from_index, expected, 0.0);
  EXPECT_EQ(info.mapping.offset, 0.0);
  EXPECT_EQ(info.mapping.scale, 1.0);
  EXPECT_EQ(readAllSamples(**src), std::vector<Scalar>(v.begin(), v.end()));
}

TEST(NrrdReader, DetachedGzipBigEndian) {
  ScratchDir dir("nrrd-detached-gz");
  test::writeFile(dir / "d.raw.gz", gzipBytes(encode(kShorts, Endian::Big)));
  test::writeFile(dir / "d.nhdr", "NRRD0004\ndimension: 3\nsizes: 3 2 2\ntype: short\n"
                                  "encoding: gzip\nendian: big\nspacings: 1 1 2.5\n"
                                  "data file: d.raw.gz\n");
  auto src = openNrrd((dir / "d.nhdr").string());
  ASSERT_TRUE(src.ok()) << src.error().message;
  EXPECT_EQ((*src)->info().spacing, glm::dvec3(1.0, 1.0, 2.5));
  EXPECT_EQ(dataValues(**src), std::vector<double>(kShorts.begin(), kShorts.end()));
}

// Spacings without directions give a diagonal, and a declared origin still translates.
TEST(NrrdReader, OriginWithoutDirections) {
  ScratchDir dir("nrrd-origin");
  test::writeFile(dir / "o.nrrd",
                  nrrdHeader("short", "raw", "3 2 2",
                             "space: left-posterior-superior\nspace origin: (1,-2,3)\n") +
                      "\n" + encode(kShorts));
  auto src = openNrrd((dir / "o.nrrd").string());
  ASSERT_TRUE(src.ok()) << src.error().message;
  glm::dmat4 expected(1.0);
  expected[3] = {1.0, -2.0, 3.0, 1.0};
  expectMatrixNear((*src)->info().physical_from_index, expected, 0.0);
  EXPECT_EQ((*src)->info().spacing, glm::dvec3(1.0));
}

// Each type's values come back in data units, to within half an internal step.
// type is the header's spelling; described is the project's name for it in the description.
template <class T>
void checkNrrdType(const std::string& type, const std::vector<T>& v, const std::string& described) {
  ScratchDir dir("nrrd-" + type);
  test::writeFile(dir / "t.nrrd", nrrdHeader(type, "raw", "2 2 2") + "\n" + encode(v));
  auto src = openNrrd((dir / "t.nrrd").string());
  ASSERT_TRUE(src.ok()) << type << ": " << src.error().message;
  const auto data = dataValues(**src);
  ASSERT_EQ(data.size(), v.size()) << type;
  const double step = (*src)->info().mapping.scale;
  for (std::size_t i = 0; i < v.size(); ++i)
    EXPECT_NEAR(data[i], double(v[i]), step / 2 + 1e-9 * std::abs(double(v[i]))) << type << " " << i;
  EXPECT_NE((*src)->info().description.find("NRRD " + described), std::string::npos)
      << (*src)->info().description;
}

TEST(NrrdReader, AllCommonScalarTypes) {
  checkNrrdType<std::uint8_t>("uchar", {0, 1, 2, 50, 100, 200, 254, 255}, "uint8");
  checkNrrdType<std::int8_t>("signed char", {-128, -5, 0, 3, 17, 100, 127, -1}, "int8");
  checkNrrdType<std::uint16_t>("ushort", {0, 1, 1000, 30000, 65535, 2, 3, 4}, "uint16");
  checkNrrdType<std::int16_t>("short", {-32768, -2, 0, 9, 77, 1000, 32767, 4}, "int16");
  checkNrrdType<std::int32_t>("int", {-100000, -5, 0, 5, 70000, 123456, 1, 2}, "int32");
  checkNrrdType<std::uint32_t>("uint", {0, 1, 4000000000u, 5, 60000, 123456, 7, 8}, "uint32");
  checkNrrdType<float>("float", {-1.5f, 0.0f, 0.25f, 1e3f, 2.0f, -3.0f, 0.5f, 8.0f}, "float32");
  checkNrrdType<double>("double", {-1e6, 0.0, 0.125, 1e6, 2.0, -3.0, 0.5, 8.0}, "float64");
  checkNrrdType<std::int64_t>("int64", {-5, 0, 1, 2, 3, 4, 5, 6}, "int64");
}

TEST(NrrdReader, SmallRangeIntegersKeepUnitSteps) {
  ScratchDir dir("nrrd-int-steps");
  const std::vector<std::int32_t> v{-5, -4, 0, 1, 2, 3, 1000, 7};
  test::writeFile(dir / "i.nrrd", nrrdHeader("int", "raw", "2 2 2") + "\n" + encode(v));
  auto src = openNrrd((dir / "i.nrrd").string());
  ASSERT_TRUE(src.ok()) << src.error().message;
  EXPECT_EQ((*src)->info().mapping.scale, 1.0);
  EXPECT_EQ(dataValues(**src), std::vector<double>(v.begin(), v.end()));
}

TEST(NrrdReader, UnknownEncoding) {
  ScratchDir dir("nrrd-enc");
  test::writeFile(dir / "e.nrrd", nrrdHeader("short", "lzma4") + "\n" + encode(kShorts));
  expectError(openNrrd((dir / "e.nrrd").string()), dir / "e.nrrd", "encoding \"lzma4\"");
}

TEST(NrrdReader, UnknownType) {
  ScratchDir dir("nrrd-type");
  test::writeFile(dir / "t.nrrd", nrrdHeader("quaternion", "raw") + "\n" + encode(kShorts));
  expectError(openNrrd((dir / "t.nrrd").string()), dir / "t.nrrd", "type \"quaternion\"");
}

TEST(NrrdReader, BlockTypeIsNotAScalar) {
  ScratchDir dir("nrrd-block");
  test::writeFile(dir / "b.nrrd", nrrdHeader("block", "raw", "2 2 2", "block size: 2\n") + "\n" +
                                      std::string(16, 'x'));
  expectError(openNrrd((dir / "b.nrrd").string()), dir / "b.nrrd", "not supported");
}

TEST(NrrdReader, NotThreeDimensional) {
  ScratchDir dir("nrrd-dim");
  test::writeFile(dir / "two.nrrd", nrrdHeader("short", "raw", "6 2") + "\n" + encode(kShorts));
  expectError(openNrrd((dir / "two.nrrd").string()), dir / "two.nrrd", "NRRD has dimension 2");
  test::writeFile(dir / "four.nrrd", nrrdHeader("short", "raw", "3 2 1 2") + "\n" + encode(kShorts));
  expectError(openNrrd((dir / "four.nrrd").string()), dir / "four.nrrd", "NRRD has dimension 4");
}

TEST(NrrdReader, TruncatedDataAndMissingFile) {
  ScratchDir dir("nrrd-trunc");
  test::writeFile(dir / "t.nrrd", nrrdHeader("short", "raw") + "\n" + encode(kShorts).substr(0, 10));
  expectError(openNrrd((dir / "t.nrrd").string()), dir / "t.nrrd", "cannot read NRRD: data is truncated");
  test::writeFile(dir / "g.nrrd", nrrdHeader("short", "gzip") + "\n" +
                                      gzipBytes(encode(kShorts).substr(0, 10)));
  expectError(openNrrd((dir / "g.nrrd").string()), dir / "g.nrrd", "cannot read NRRD: data is truncated");
  test::writeFile(dir / "m.nhdr", nrrdHeader("short", "raw", "3 2 2", "data file: gone.raw\n"));
  expectError(openNrrd((dir / "m.nhdr").string()), dir / "m.nhdr", "gone.raw");
  expectError(openNrrd((dir / "none.nrrd").string()), dir / "none.nrrd", "cannot read NRRD");
}

TEST(NrrdReader, NonFiniteFloatIsAnError) {
  ScratchDir dir("nrrd-nan");
  const std::vector<float> v{0, 1, 2, 3, NAN, 5, 6, 7};
  test::writeFile(dir / "n.nrrd", nrrdHeader("float", "raw", "2 2 2") + "\n" + encode(v));
  expectError(openNrrd((dir / "n.nrrd").string()), dir / "n.nrrd", "sample 4 is NaN or infinite");
}

// The real CT head: a detached header whose data is spread over 93 slice files. Checked voxel
// by voxel against the slice files read directly.
TEST(NrrdReader, RealHeadsqQuarter) {
  const auto real = test::realDataDir();
  if (real.empty()) GTEST_SKIP() << "../shared/data/real is absent";
  const auto dir = real / "vtk-data" / "headsq";
  auto src = openNrrd((dir / "quarter.nhdr").string());
  ASSERT_TRUE(src.ok()) << src.error().message;
  const VolumeInfo& info = (*src)->info();
  EXPECT_EQ(info.dims, glm::u32vec3(64, 64, 93));
  EXPECT_NEAR(info.spacing.x, 3.2, 1e-12);
  EXPECT_NEAR(info.spacing.y, 3.2, 1e-12);
  EXPECT_NEAR(info.spacing.z, 1.5, 1e-12);
  EXPECT_EQ(info.mapping.offset, -32768.0);
  const auto data = dataValues(**src);
  ASSERT_EQ(data.size(), 64u * 64u * 93u);
  for (int z = 0; z < 93; z += 23) {
    std::ifstream in(dir / ("quarter." + std::to_string(z + 1)), std::ios::binary);
    std::vector<std::int16_t> slice(64 * 64);
    in.read(reinterpret_cast<char*>(slice.data()), std::streamsize(slice.size() * 2));
    ASSERT_TRUE(in) << "slice file " << z + 1;
    for (std::size_t i = 0; i < slice.size(); ++i)
      ASSERT_EQ(data[std::size_t(z) * 4096 + i], slice[i]) << "z " << z << " i " << i;
  }
}

// ---- NIfTI --------------------------------------------------------------------------------

struct NiftiSpec {
  int version = 1;
  std::vector<std::int64_t> dims{3, 2, 2, 2};  // dim[0], dim[1], ...
  std::int16_t datatype = 4;                    // DT_INT16
  std::int16_t bitpix = 16;
  glm::dvec3 pixdim{1.0};
  double slope = 0.0, inter = 0.0;
  int qform_code = 0, sform_code = 0;
  glm::dvec3 quatern{0.0};  // b, c, d
  glm::dvec3 qoffset{0.0};
  glm::dmat4 srow{1.0};     // rows 0..2 used, glm column-major
};

// NIfTI-1 header, field offsets from nifti1.h, little-endian.
std::string nifti1Header(const NiftiSpec& s) {
  std::string h(352, '\0');
  putAt<std::int32_t>(h, 0, 348);
  for (std::size_t i = 0; i < s.dims.size(); ++i) putAt<std::int16_t>(h, 40 + 2 * i, std::int16_t(s.dims[i]));
  putAt<std::int16_t>(h, 70, s.datatype);
  putAt<std::int16_t>(h, 72, s.bitpix);
  putAt<float>(h, 76, 1.0f);  // qfac
  for (int a = 0; a < 3; ++a) putAt<float>(h, 80 + 4 * a, float(s.pixdim[a]));
  putAt<float>(h, 108, 352.0f);  // vox_offset
  putAt<float>(h, 112, float(s.slope));
  putAt<float>(h, 116, float(s.inter));
  putAt<std::int16_t>(h, 252, std::int16_t(s.qform_code));
  putAt<std::int16_t>(h, 254, std::int16_t(s.sform_code));
  for (int a = 0; a < 3; ++a) putAt<float>(h, 256 + 4 * a, float(s.quatern[a]));
  for (int a = 0; a < 3; ++a) putAt<float>(h, 268 + 4 * a, float(s.qoffset[a]));
  for (int r = 0; r < 3; ++r)
    for (int c = 0; c < 4; ++c) putAt<float>(h, 280 + 16 * r + 4 * c, float(s.srow[c][r]));
  std::memcpy(h.data() + 344, "n+1", 4);
  return h;
}

// NIfTI-2 header, field offsets from nifti2.h, little-endian.
std::string nifti2Header(const NiftiSpec& s) {
  std::string h(544, '\0');
  putAt<std::int32_t>(h, 0, 540);
  std::memcpy(h.data() + 4, "n+2\0\r\n\032\n", 8);
  putAt<std::int16_t>(h, 12, s.datatype);
  putAt<std::int16_t>(h, 14, s.bitpix);
  for (std::size_t i = 0; i < s.dims.size(); ++i) putAt<std::int64_t>(h, 16 + 8 * i, s.dims[i]);
  putAt<double>(h, 104, 1.0);  // qfac
  for (int a = 0; a < 3; ++a) putAt<double>(h, 112 + 8 * a, s.pixdim[a]);
  putAt<std::int64_t>(h, 168, 544);  // vox_offset
  putAt<double>(h, 176, s.slope);
  putAt<double>(h, 184, s.inter);
  putAt<std::int32_t>(h, 344, s.qform_code);
  putAt<std::int32_t>(h, 348, s.sform_code);
  for (int a = 0; a < 3; ++a) putAt<double>(h, 352 + 8 * a, s.quatern[a]);
  for (int a = 0; a < 3; ++a) putAt<double>(h, 376 + 8 * a, s.qoffset[a]);
  for (int r = 0; r < 3; ++r)
    for (int c = 0; c < 4; ++c) putAt<double>(h, 400 + 32 * r + 8 * c, s.srow[c][r]);
  return h;
}

std::string niftiFile(const NiftiSpec& s, const std::string& data) {
  return (s.version == 1 ? nifti1Header(s) : nifti2Header(s)) + data;
}

glm::dmat4 exampleSform() {
  glm::dmat4 m(0.0);
  m[0] = {0.0, -1.5, 0.0, 0.0};  // i runs along -y
  m[1] = {2.0, 0.0, 0.0, 0.0};   // j along +x
  m[2] = {0.0, 0.0, 3.0, 0.0};
  m[3] = {-10.0, 5.0, 7.5, 1.0};
  return m;
}

class NiftiVersion : public ::testing::TestWithParam<int> {};

TEST_P(NiftiVersion, Int16WithScalingAndSform) {
  ScratchDir dir("nifti-s16");
  NiftiSpec s;
  s.version = GetParam();
  s.pixdim = {1.5, 2.0, 3.0};
  s.slope = 2.0;
  s.inter = -10.0;
  s.sform_code = 1;
  s.srow = exampleSform();
  const std::vector<std::int16_t> v{-300, -1, 0, 1, 2, 1000, 32767, -32768};
  test::writeFile(dir / "s.nii", niftiFile(s, encode(v)));
  auto src = openNifti((dir / "s.nii").string());
  ASSERT_TRUE(src.ok()) << src.error().message;
  const VolumeInfo& info = (*src)->info();
  EXPECT_EQ(info.dims, glm::u32vec3(2, 2, 2));
  EXPECT_EQ(info.spacing, glm::dvec3(1.5, 2.0, 3.0));
  expectMatrixNear(info.physical_from_index, exampleSform(), 1e-6);
  const auto data = dataValues(**src);
  ASSERT_EQ(data.size(), v.size());
  for (std::size_t i = 0; i < v.size(); ++i) EXPECT_DOUBLE_EQ(data[i], 2.0 * v[i] - 10.0) << i;
  const std::string expected_format = GetParam() == 1 ? "NIfTI-1 int16" : "NIfTI-2 int16";
  EXPECT_NE(info.description.find(expected_format), std::string::npos) << info.description;
}

TEST_P(NiftiVersion, Float32GzipWithQform) {
  ScratchDir dir("nifti-f32");
  NiftiSpec s;
  s.version = GetParam();
  s.datatype = 16;  // DT_FLOAT32
  s.bitpix = 32;
  s.pixdim = {2.0, 2.0, 4.0};
  s.qform_code = 1;
  s.quatern = {0.0, 0.0, 1.0};  // 180 degrees about z: i -> -x, j -> -y
  s.qoffset = {1.0, 2.0, 3.0};
  const std::vector<float> v{-1.0f, 0.5f, 2.0f, 4.0f, 8.0f, 0.0f, 3.0f, 1.0f};
  writeGzip(dir / "f.nii.gz", niftiFile(s, encode(v)));
  auto src = openNifti((dir / "f.nii.gz").string());
  ASSERT_TRUE(src.ok()) << src.error().message;
  const VolumeInfo& info = (*src)->info();
  glm::dmat4 expected(0.0);
  expected[0] = {-2.0, 0.0, 0.0, 0.0};
  expected[1] = {0.0, -2.0, 0.0, 0.0};
  expected[2] = {0.0, 0.0, 4.0, 0.0};
  expected[3] = {1.0, 2.0, 3.0, 1.0};
  expectMatrixNear(info.physical_from_index, expected, 1e-6);
  EXPECT_DOUBLE_EQ(info.mapping.offset, -1.0);
  const auto data = dataValues(**src);
  ASSERT_EQ(data.size(), v.size());
  for (std::size_t i = 0; i < v.size(); ++i)
    EXPECT_NEAR(data[i], v[i], info.mapping.scale / 2 + 1e-12) << i;
}

INSTANTIATE_TEST_SUITE_P(Versions, NiftiVersion, ::testing::Values(1, 2),
                         [](const auto& p) { return "NIfTI" + std::to_string(p.param); });

TEST(NiftiReader, UInt8SlopeZeroMeansNoScaling) {
  ScratchDir dir("nifti-u8");
  NiftiSpec s;
  s.datatype = 2;  // DT_UINT8
  s.bitpix = 8;
  s.slope = 0.0;
  s.inter = 50.0;  // ignored with slope 0
  const std::vector<std::uint8_t> v{0, 1, 2, 3, 4, 128, 254, 255};
  writeGzip(dir / "u.nii.gz", niftiFile(s, encode(v)));
  auto src = openNifti((dir / "u.nii.gz").string());
  ASSERT_TRUE(src.ok()) << src.error().message;
  EXPECT_EQ((*src)->info().mapping.offset, 0.0);
  EXPECT_EQ((*src)->info().mapping.scale, 1.0);
  EXPECT_EQ(readAllSamples(**src), std::vector<Scalar>(v.begin(), v.end()));
}

// int32 whose stored range fits 16 bits is kept exactly, with the scaling in the mapping.
TEST(NiftiReader, NarrowInt32WithScalingIsExact) {
  ScratchDir dir("nifti-i32");
  NiftiSpec s;
  s.datatype = 8;  // DT_INT32
  s.bitpix = 32;
  s.slope = -0.5;
  s.inter = 3.0;
  const std::vector<std::int32_t> v{-70000, -69999, -69000, -50000, -10000, -4465, -4466, -5000};
  test::writeFile(dir / "i.nii", niftiFile(s, encode(v)));
  auto src = openNifti((dir / "i.nii").string());
  ASSERT_TRUE(src.ok()) << src.error().message;
  EXPECT_EQ((*src)->info().mapping.scale, -0.5);
  const auto data = dataValues(**src);
  ASSERT_EQ(data.size(), v.size());
  for (std::size_t i = 0; i < v.size(); ++i) EXPECT_EQ(data[i], -0.5 * v[i] + 3.0) << i;
}

TEST(NiftiReader, FourDimensionalUsesVolumeZero) {
  ScratchDir dir("nifti-4d");
  NiftiSpec s;
  s.dims = {4, 2, 2, 1, 3};
  std::vector<std::int16_t> v;
  for (int t = 0; t < 3; ++t)
    for (int i = 0; i < 4; ++i) v.push_back(std::int16_t(100 * t + i));
  test::writeFile(dir / "t.nii", niftiFile(s, encode(v)));
  auto src = openNifti((dir / "t.nii").string());
  ASSERT_TRUE(src.ok()) << src.error().message;
  EXPECT_EQ((*src)->info().dims, glm::u32vec3(2, 2, 1));
  EXPECT_EQ(dataValues(**src), (std::vector<double>{0, 1, 2, 3}));
  EXPECT_NE((*src)->info().description.find("4-D: using volume 0 of 3"), std::string::npos)
      << (*src)->info().description;
}

TEST(NiftiReader, BadSizeofHdr) {
  ScratchDir dir("nifti-sizeof");
  std::string bytes = niftiFile({}, encode(std::vector<std::int16_t>(8, 1)));
  putAt<std::int32_t>(bytes, 0, 349);
  test::writeFile(dir / "b.nii", bytes);
  expectError(openNifti((dir / "b.nii").string()), dir / "b.nii", "sizeof_hdr is 349");
  writeGzip(dir / "b.nii.gz", bytes);
  expectError(openNifti((dir / "b.nii.gz").string()), dir / "b.nii.gz", "sizeof_hdr is 349");
}

TEST(NiftiReader, BadDims) {
  ScratchDir dir("nifti-dims");
  NiftiSpec s;
  s.dims = {0, 2, 2, 2};
  test::writeFile(dir / "rank.nii", niftiFile(s, encode(std::vector<std::int16_t>(8, 1))));
  expectError(openNifti((dir / "rank.nii").string()), dir / "rank.nii", "dim[0] is 0");
  s.version = 2;
  s.dims = {3, 2, -4, 2};
  test::writeFile(dir / "neg.nii", niftiFile(s, encode(std::vector<std::int16_t>(8, 1))));
  expectError(openNifti((dir / "neg.nii").string()), dir / "neg.nii", "dim[2] is -4");
}

// A big-endian header and data: the byte order comes from sizeof_hdr, as nifti2 detects it.
TEST(NiftiReader, BigEndianFile) {
  ScratchDir dir("nifti-be");
  std::string bytes = niftiFile({}, encode(std::vector<std::int16_t>{1, -2, 3, -4, 5, 6, 7, 8}, Endian::Big));
  auto swap_at = [&](std::size_t offset, std::size_t size) {
    std::reverse(bytes.begin() + std::ptrdiff_t(offset), bytes.begin() + std::ptrdiff_t(offset + size));
  };
  swap_at(0, 4);
  for (std::size_t i = 0; i < 8; ++i) swap_at(40 + 2 * i, 2);  // dim
  swap_at(70, 2);                                               // datatype
  swap_at(72, 2);                                               // bitpix
  for (std::size_t i = 0; i < 8; ++i) swap_at(76 + 4 * i, 4);   // pixdim
  swap_at(108, 4);                                              // vox_offset
  test::writeFile(dir / "be.nii", bytes);
  auto src = openNifti((dir / "be.nii").string());
  ASSERT_TRUE(src.ok()) << src.error().message;
  EXPECT_EQ(dataValues(**src), (std::vector<double>{1, -2, 3, -4, 5, 6, 7, 8}));
}

TEST(NiftiReader, TruncatedData) {
  ScratchDir dir("nifti-trunc");
  const std::string bytes = niftiFile({}, encode(std::vector<std::int16_t>(8, 1)));
  test::writeFile(dir / "t.nii", bytes.substr(0, bytes.size() - 3));
  expectError(openNifti((dir / "t.nii").string()), dir / "t.nii", "truncated NIfTI");
  writeGzip(dir / "t.nii.gz", bytes.substr(0, bytes.size() - 3));
  expectError(openNifti((dir / "t.nii.gz").string()), dir / "t.nii.gz", "truncated NIfTI");
}

TEST(NiftiReader, TruncatedHeaderAndMissingFile) {
  ScratchDir dir("nifti-short");
  test::writeFile(dir / "h.nii", niftiFile({}, "").substr(0, 200));
  expectError(openNifti((dir / "h.nii").string()), dir / "h.nii", "truncated NIfTI header");
  test::writeFile(dir / "e.nii", "ab");
  expectError(openNifti((dir / "e.nii").string()), dir / "e.nii", "too short");
  expectError(openNifti((dir / "none.nii").string()), dir / "none.nii", "cannot open");
  expectError(openNifti(dir.path().string()), dir.path(), "not a regular file");
}

TEST(NiftiReader, UnsupportedDatatype) {
  ScratchDir dir("nifti-complex");
  NiftiSpec s;
  s.datatype = 32;  // DT_COMPLEX64
  s.bitpix = 64;
  test::writeFile(dir / "c.nii", niftiFile(s, std::string(8 * 8, '\0')));
  expectError(openNifti((dir / "c.nii").string()), dir / "c.nii", "COMPLEX64 data is not supported");
}

// The real NIfTI files: dims and types as their headers say (read with a separate script),
// scaling and orientation as declared.
struct RealNifti {
  const char* path;
  glm::u32vec3 dims;
  glm::dvec3 spacing;
  const char* description_part;
};

TEST(NiftiReader, RealFiles) {
  const auto real = test::realDataDir();
  if (real.empty()) GTEST_SKIP() << "../shared/data/real is absent";
  const RealNifti files[] = {
      {"vtk-data/avg152T1_RL_nifti.nii.gz", {91, 109, 91}, {2, 2, 2}, "NIfTI-1 uint8"},
      {"vtk-data/minimal.nii.gz", {64, 64, 10}, {3, 3, 3}, "NIfTI-1 uint8"},
      {"nibabel/example_nifti2.nii.gz", {32, 20, 12}, {2, 2, 2.2}, "4-D: using volume 0 of 2"},
      {"nibabel/anatomical.nii", {33, 41, 25}, {2, 2, 2}, "NIfTI-1 int16"},
      {"nibabel/example4d.nii.gz", {128, 96, 24}, {2, 2, 2.2}, "4-D: using volume 0 of 2"},
      {"nibabel/standard.nii.gz", {4, 5, 7}, {1, 3, 2}, "NIfTI-1 uint8"},
  };
  for (const RealNifti& f : files) {
    auto src = openNifti((real / f.path).string());
    ASSERT_TRUE(src.ok()) << src.error().message;
    const VolumeInfo& info = (*src)->info();
    EXPECT_EQ(info.dims, f.dims) << f.path;
    for (int a = 0; a < 3; ++a) EXPECT_NEAR(info.spacing[a], f.spacing[a], 1e-5) << f.path;
    EXPECT_NE(info.description.find(f.description_part), std::string::npos) << info.description;
    const auto samples = readAllSamples(**src);
    EXPECT_EQ(samples.size(), info.voxelCount()) << f.path;
    // A real scan is not constant.
    EXPECT_NE(*std::min_element(samples.begin(), samples.end()),
              *std::max_element(samples.begin(), samples.end())) << f.path;
  }
}

// nibabel's documentation prints this file's affine (the sform, rounded to 2 decimals).
TEST(NiftiReader, RealExample4dKeepsItsSform) {
  const auto real = test::realDataDir();
  if (real.empty()) GTEST_SKIP() << "../shared/data/real is absent";
  auto src = openNifti((real / "nibabel/example4d.nii.gz").string());
  ASSERT_TRUE(src.ok()) << src.error().message;
  glm::dmat4 expected(0.0);
  expected[0] = {-2.0, 0.0, 0.0, 0.0};
  expected[1] = {0.0, 1.97, 0.32, 0.0};
  expected[2] = {0.0, -0.36, 2.17, 0.0};
  expected[3] = {117.86, -35.72, -7.25, 1.0};
  expectMatrixNear((*src)->info().physical_from_index, expected, 0.01);
}

TEST(NiftiReader, RealNifti2IsVersion2WithSform) {
  const auto real = test::realDataDir();
  if (real.empty()) GTEST_SKIP() << "../shared/data/real is absent";
  auto src = openNifti((real / "nibabel/example_nifti2.nii.gz").string());
  ASSERT_TRUE(src.ok()) << src.error().message;
  const VolumeInfo& info = (*src)->info();
  EXPECT_NE(info.description.find("NIfTI-2 int16"), std::string::npos) << info.description;
  EXPECT_NE(info.description.find("sform"), std::string::npos) << info.description;
  // The sform's column lengths are the voxel sizes.
  for (int a = 0; a < 3; ++a)
    EXPECT_NEAR(glm::length(glm::dvec3(info.physical_from_index[a])), info.spacing[a], 1e-4);
}

// openVolume() picks the reader by file name; each reader's result comes through unchanged.
TEST(OpenVolume, DispatchesToTheFileReaders) {
  ScratchDir dir("open-volume");
  test::writeFile(dir / "a.nrrd", nrrdHeader("short", "raw") + "\n" + encode(kShorts));
  writeGzip(dir / "b.nii.gz", niftiFile({}, encode(std::vector<std::int16_t>{1, 2, 3, 4, 5, 6, 7, 8})));
  test::writeFile(dir / "c.bin", encode(std::vector<std::uint16_t>{9, 8, 7, 6, 5, 4, 3, 2}));
  auto nrrd = openVolume((dir / "a.nrrd").string());
  ASSERT_TRUE(nrrd.ok()) << nrrd.error().message;
  EXPECT_NE((*nrrd)->info().description.find("NRRD"), std::string::npos);
  auto nifti = openVolume((dir / "b.nii.gz").string());
  ASSERT_TRUE(nifti.ok()) << nifti.error().message;
  EXPECT_EQ(dataValues(**nifti), (std::vector<double>{1, 2, 3, 4, 5, 6, 7, 8}));
  auto raw = openVolume((dir / "c.bin").string(), rawOptions({2, 2, 2}, RawType::UInt16));
  ASSERT_TRUE(raw.ok()) << raw.error().message;
  EXPECT_EQ(readAllSamples(**raw), (std::vector<Scalar>{9, 8, 7, 6, 5, 4, 3, 2}));
  expectError(openVolume((dir / "c.bin").string(), rawOptions({2, 2, 3}, RawType::UInt16)),
              dir / "c.bin", "need 24 bytes");
}

}  // namespace
}  // namespace volroam
