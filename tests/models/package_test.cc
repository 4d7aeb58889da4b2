// Tests for the torch-free package layer: safetensors reader/writer, model
// package manifest and checksums, and tensor validation.
#include <unistd.h>

#include <cmath>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <limits>
#include <sstream>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "absl/strings/str_cat.h"
#include "gmock/gmock.h"
#include "gtest/gtest.h"
#include "models/model_config.h"
#include "models/package/model_package.h"
#include "models/package/safetensors.h"
#include "models/package/sha256.h"
#include "nlohmann/json.hpp"

namespace gcvla {
namespace {

using ::testing::ElementsAre;
using ::testing::HasSubstr;
using ::testing::StartsWith;
using Json = nlohmann::json;

std::string ReadFile(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  std::ostringstream out;
  out << in.rdbuf();
  return out.str();
}

void WriteFile(const std::string& path, const std::string& bytes) {
  std::ofstream out(path, std::ios::binary | std::ios::trunc);
  out << bytes;
}

// A fresh directory per test (and per call), so parallel ctest runs and
// reruns never see each other's packages.
std::string UniqueDir(const std::string& suffix = "") {
  static int counter = 0;
  const std::string dir = absl::StrCat(
      testing::TempDir(), "/gcvla_package_test_", getpid(), "_",
      testing::UnitTest::GetInstance()->current_test_info()->name(), "_",
      counter++, suffix);
  std::filesystem::remove_all(dir);
  return dir;
}

// A safetensors file with a hand-written header, for refusals the writer
// cannot produce.
std::string MakeFile(const std::string& header, const std::string& data) {
  std::string out(8, '\0');
  const uint64_t size = header.size();
  std::memcpy(out.data(), &size, 8);
  return out + header + data;
}

std::string FloatBytes(std::vector<float> values) {
  return std::string(reinterpret_cast<const char*>(values.data()),
                     values.size() * sizeof(float));
}

absl::Status ParseStatus(const std::string& bytes) {
  return ParseSafetensors(bytes, "w.safetensors").status();
}

ModelConfig TinyConfig() {
  absl::StatusOr<ModelConfig> config = ModelConfig::FromJson(
      ReadFile(std::string(GCVLA_SOURCE_DIR) + "/models/configs/tiny.json"));
  EXPECT_TRUE(config.ok()) << config.status();
  return config.ok() ? *config : ModelConfig();
}

std::vector<TensorToWrite> SomeTensors() {
  return {{"vlm.blocks.0.attn.q_proj.weight", {2, 3}, {1, 2, 3, 4, 5, 6}},
          {"action_expert.out.bias", {4}, {0.5f, -0.25f, 1e-30f, -0.f}},
          {"gc.codebook", {1, 1}, {3.25f}}};
}

// ---------------------------------------------------------------------------
// safetensors

TEST(SafetensorsTest, RoundTripIsBitExact) {
  const float denormal = std::numeric_limits<float>::denorm_min();
  const std::vector<TensorToWrite> tensors = {
      {"b.weight", {2, 3}, {1.f, -2.5f, 1e-38f, denormal, -0.f, 3.4e38f}},
      {"a.bias", {3}, {0.1f, 0.2f, 0.3f}},
      {"c.scalar", {}, {42.f}},
      {"d.empty", {0, 4}, {}}};
  const std::string bytes =
      SerializeSafetensors(tensors, {{"format", "gcvla"}, {"k", "v"}});
  absl::StatusOr<SafetensorsFile> file = ParseSafetensors(bytes, "test");
  ASSERT_TRUE(file.ok()) << file.status();

  ASSERT_EQ(file->entries().size(), 4u);
  const std::vector<std::string> names = {"a.bias", "b.weight", "c.scalar",
                                          "d.empty"};
  for (size_t i = 0; i < names.size(); ++i) {
    EXPECT_EQ(file->entries()[i].name, names[i]);
    EXPECT_EQ(file->entries()[i].dtype, "F32");
  }
  // Laid out in name order: a.bias [0,12), b.weight [12,36), c [36,40).
  const TensorEntry* b = file->Find("b.weight");
  ASSERT_NE(b, nullptr);
  EXPECT_THAT(b->shape, ElementsAre(2, 3));
  EXPECT_EQ(b->begin, 12u);
  EXPECT_EQ(b->end, 36u);
  EXPECT_TRUE(file->Find("c.scalar")->shape.empty());
  EXPECT_THAT(file->Find("d.empty")->shape, ElementsAre(0, 4));
  EXPECT_EQ(file->Find("missing"), nullptr);

  absl::Span<const float> values = file->F32(*b);
  ASSERT_EQ(values.size(), 6u);
  EXPECT_EQ(std::memcmp(values.data(), tensors[0].data.data(), 24), 0);
  EXPECT_TRUE(std::signbit(values[4]));
  EXPECT_THAT(file->F32(*file->Find("a.bias")), ElementsAre(0.1f, 0.2f, 0.3f));
  EXPECT_THAT(file->F32(*file->Find("c.scalar")), ElementsAre(42.f));
  EXPECT_TRUE(file->F32(*file->Find("d.empty")).empty());
  EXPECT_EQ(file->metadata(), (std::map<std::string, std::string>{
                                  {"format", "gcvla"}, {"k", "v"}}));
}

TEST(SafetensorsTest, SerializationIsDeterministicAndOrderIndependent) {
  std::vector<TensorToWrite> tensors = SomeTensors();
  const std::string first = SerializeSafetensors(tensors, {{"k", "v"}});
  EXPECT_EQ(SerializeSafetensors(tensors, {{"k", "v"}}), first);
  std::reverse(tensors.begin(), tensors.end());
  EXPECT_EQ(SerializeSafetensors(tensors, {{"k", "v"}}), first);
  EXPECT_EQ(Sha256Hex(SerializeSafetensors(tensors, {{"k", "v"}})),
            Sha256Hex(first));
}

TEST(SafetensorsTest, HeaderIsCompactSortedAndPaddedToEightBytes) {
  const std::string bytes =
      SerializeSafetensors({{"w", {2}, {1.f, 2.f}}}, {{"k", "v"}});
  const std::string json =
      R"({"__metadata__":{"k":"v"},"w":{"data_offsets":[0,8],"dtype":"F32","shape":[2]}})";
  ASSERT_EQ(json.size(), 79u);  // so 1 space of padding makes 80
  uint64_t header_size = 0;
  std::memcpy(&header_size, bytes.data(), 8);
  EXPECT_EQ(header_size, 80u);
  EXPECT_EQ(bytes.substr(8, 80), json + " ");
  EXPECT_EQ(bytes.size(), 8u + 80u + 8u);
  EXPECT_EQ(bytes.substr(88), FloatBytes({1.f, 2.f}));
}

TEST(SafetensorsTest, EmptyMetadataIsOmitted) {
  const std::string bytes = SerializeSafetensors({}, {});
  EXPECT_EQ(bytes, MakeFile("{}      ", ""));
  absl::StatusOr<SafetensorsFile> file = ParseSafetensors(bytes, "test");
  ASSERT_TRUE(file.ok()) << file.status();
  EXPECT_TRUE(file->entries().empty());
  EXPECT_TRUE(file->metadata().empty());
}

TEST(SafetensorsTest, MisalignedF32TensorIsReadThroughACopy) {
  // A 1-byte U8 tensor first puts the F32 data at an odd offset.
  const std::string bytes =
      MakeFile(R"({"a":{"dtype":"U8","shape":[1],"data_offsets":[0,1]},)"
               R"("b":{"dtype":"F32","shape":[2],"data_offsets":[1,9]}})",
               std::string("\x07", 1) + FloatBytes({1.5f, -7.f}));
  absl::StatusOr<SafetensorsFile> file = ParseSafetensors(bytes, "test");
  ASSERT_TRUE(file.ok()) << file.status();
  absl::Span<const float> b = file->F32(*file->Find("b"));
  EXPECT_EQ(reinterpret_cast<uintptr_t>(b.data()) % alignof(float), 0u);
  EXPECT_THAT(b, ElementsAre(1.5f, -7.f));
  EXPECT_TRUE(file->F32(*file->Find("a")).empty());  // not F32
  EXPECT_EQ(file->RawData(*file->Find("a")), std::string("\x07", 1));
  // A moved file still points at valid data.
  SafetensorsFile moved = *std::move(file);
  EXPECT_THAT(moved.F32(*moved.Find("b")), ElementsAre(1.5f, -7.f));
}

TEST(SafetensorsTest, RefusesFileShorterThanLengthPrefix) {
  absl::Status status = ParseStatus("12345");
  EXPECT_EQ(status.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(status.message(),
            "w.safetensors: file is 5 bytes, shorter than the 8-byte header "
            "length");
}

TEST(SafetensorsTest, RefusesHeaderLengthBeyondFile) {
  std::string bytes = MakeFile("{}", "");
  bytes[0] = 100;  // claims a 100-byte header; only 2 bytes follow
  EXPECT_EQ(ParseStatus(bytes).message(),
            "w.safetensors: truncated: header length 100 but only 2 bytes "
            "follow the length prefix");
}

TEST(SafetensorsTest, RefusesHeaderThatIsNotJson) {
  EXPECT_EQ(ParseStatus(MakeFile("{not json", "")).message(),
            "w.safetensors: bad header: not valid JSON");
  EXPECT_EQ(ParseStatus(MakeFile("[1, 2]", "")).message(),
            "w.safetensors: bad header: not a JSON object");
}

TEST(SafetensorsTest, RefusesEntryWithoutDataOffsets) {
  EXPECT_EQ(ParseStatus(MakeFile(R"({"w":{"dtype":"F32","shape":[1]}})",
                                 FloatBytes({1.f})))
                .message(),
            "w.safetensors: bad header: tensor 'w' has no data_offsets");
}

TEST(SafetensorsTest, RefusesUnknownDtype) {
  EXPECT_EQ(ParseStatus(MakeFile(R"({"w":{"dtype":"F17","shape":[1],)"
                                 R"("data_offsets":[0,4]}})",
                                 FloatBytes({1.f})))
                .message(),
            "w.safetensors: tensor 'w' has unknown dtype 'F17'");
}

TEST(SafetensorsTest, RefusesNegativeDimensionAndReversedOffsets) {
  EXPECT_EQ(ParseStatus(MakeFile(R"({"w":{"dtype":"F32","shape":[2,-1],)"
                                 R"("data_offsets":[0,0]}})",
                                 ""))
                .message(),
            "w.safetensors: tensor 'w' has negative dimension -1 in shape "
            "[2,-1]");
  EXPECT_EQ(ParseStatus(MakeFile(R"({"w":{"dtype":"F32","shape":[1],)"
                                 R"("data_offsets":[4,0]}})",
                                 FloatBytes({1.f})))
                .message(),
            "w.safetensors: tensor 'w' has data_offsets [4, 0]: end before "
            "begin");
}

TEST(SafetensorsTest, RefusesByteLengthThatDoesNotMatchShape) {
  EXPECT_EQ(ParseStatus(MakeFile(R"({"w":{"dtype":"F32","shape":[3],)"
                                 R"("data_offsets":[0,8]}})",
                                 FloatBytes({1.f, 2.f})))
                .message(),
            "w.safetensors: tensor 'w' has 8 bytes but shape [3] of F32 needs "
            "3 x 4");
}

TEST(SafetensorsTest, RefusesDataBeyondFile) {
  EXPECT_EQ(ParseStatus(MakeFile(R"({"w":{"dtype":"F32","shape":[4],)"
                                 R"("data_offsets":[0,16]}})",
                                 FloatBytes({1.f, 2.f})))
                .message(),
            "w.safetensors: truncated: tensor 'w' needs bytes [0, 16) but "
            "data section has 8");
}

TEST(SafetensorsTest, RefusesOverlappingTensors) {
  EXPECT_EQ(ParseStatus(MakeFile(R"({"a":{"dtype":"F32","shape":[2],)"
                                 R"("data_offsets":[0,8]},)"
                                 R"("b":{"dtype":"F32","shape":[1],)"
                                 R"("data_offsets":[4,8]}})",
                                 FloatBytes({1.f, 2.f})))
                .message(),
            "w.safetensors: tensors 'a' [0, 8) and 'b' [4, 8) overlap");
}

// ---------------------------------------------------------------------------
// Model package

TEST(ModelPackageTest, WriteThenReadRoundTrips) {
  const std::string dir = UniqueDir();
  const ModelConfig config = TinyConfig();
  ASSERT_TRUE(WriteModelPackage(dir, config, SomeTensors()).ok());

  absl::StatusOr<ModelPackage> package = ReadModelPackage(dir);
  ASSERT_TRUE(package.ok()) << package.status();
  EXPECT_EQ(package->dir, dir);
  EXPECT_TRUE(package->config == config);
  EXPECT_EQ(package->weights.entries().size(), 3u);
  const TensorEntry* q =
      package->weights.Find("vlm.blocks.0.attn.q_proj.weight");
  ASSERT_NE(q, nullptr);
  EXPECT_THAT(q->shape, ElementsAre(2, 3));
  EXPECT_THAT(package->weights.F32(*q), ElementsAre(1, 2, 3, 4, 5, 6));
  EXPECT_EQ(package->weights.metadata(),
            (std::map<std::string, std::string>{{"config_name", "tiny"},
                                                {"format", "gcvla"}}));

  const std::string manifest_bytes = ReadFile(dir + "/manifest.json");
  EXPECT_EQ(package->fingerprint, "sha256:" + Sha256Hex(manifest_bytes));
  EXPECT_EQ(package->fingerprint.size(), 7u + 64u);
  const Json manifest = Json::parse(manifest_bytes);
  EXPECT_EQ(manifest["format"], "gcvla-package");
  EXPECT_EQ(manifest["version"], 1);
  for (const char* file : {kConfigFile, kWeightsFile}) {
    const std::string path = dir + "/" + file;
    EXPECT_EQ(manifest["files"][file]["bytes"],
              std::filesystem::file_size(path));
    EXPECT_EQ(manifest["files"][file]["sha256"], *Sha256FileHex(path));
  }
  EXPECT_EQ(manifest_bytes, manifest.dump(2) + "\n");  // canonical form
  EXPECT_EQ(ReadFile(dir + "/config.json"), config.ToJson());
  EXPECT_FALSE(std::filesystem::exists(dir + "/manifest.json.tmp"));
}

TEST(ModelPackageTest, FingerprintIsStableAndTracksEveryWeight) {
  const std::string dir_a = UniqueDir("_a");
  const std::string dir_b = UniqueDir("_b");
  const std::string dir_c = UniqueDir("_c");
  std::vector<TensorToWrite> tensors = SomeTensors();
  ASSERT_TRUE(WriteModelPackage(dir_a, TinyConfig(), tensors).ok());
  ASSERT_TRUE(WriteModelPackage(dir_b, TinyConfig(), tensors).ok());
  for (const char* file : {kConfigFile, kWeightsFile, kManifestFile}) {
    EXPECT_EQ(ReadFile(dir_a + "/" + file), ReadFile(dir_b + "/" + file))
        << file;
  }
  // One weight moved by one ulp.
  tensors[0].data[5] = std::nextafter(tensors[0].data[5], 100.f);
  ASSERT_TRUE(WriteModelPackage(dir_c, TinyConfig(), tensors).ok());

  const std::string fp_a = ReadModelPackage(dir_a)->fingerprint;
  EXPECT_EQ(ReadModelPackage(dir_b)->fingerprint, fp_a);
  EXPECT_NE(ReadModelPackage(dir_c)->fingerprint, fp_a);
  EXPECT_EQ(ReadFile(dir_a + "/config.json"), ReadFile(dir_c + "/config.json"));
}

TEST(ModelPackageTest, WriteRefusesInconsistentTensorsAndInvalidConfig) {
  absl::Status status = WriteModelPackage(UniqueDir(), TinyConfig(),
                                          {{"w", {2, 3}, {1, 2, 3, 4, 5}}});
  EXPECT_EQ(status.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(std::string(status.message()),
              HasSubstr("tensor 'w' has 5 values but shape [2,3] holds 6"));

  status = WriteModelPackage(UniqueDir(), TinyConfig(),
                             {{"w", {1}, {1}}, {"w", {1}, {2}}});
  EXPECT_THAT(std::string(status.message()),
              HasSubstr("tensor 'w' is listed twice"));

  ModelConfig bad = TinyConfig();
  bad.patch_size = 5;
  const std::string dir = UniqueDir();
  status = WriteModelPackage(dir, bad, SomeTensors());
  EXPECT_EQ(status.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(std::string(status.message()),
              HasSubstr("config.json: image.patch_size=5 must divide "
                        "image.size=32"));
  EXPECT_FALSE(std::filesystem::exists(dir));
}

// Recomputes manifest.json from the files now in dir, so a test can damage a
// file and still get past the size and checksum checks.
void RewriteManifest(const std::string& dir) {
  Json files = Json::object();
  for (const char* file : {kConfigFile, kWeightsFile}) {
    const std::string bytes = ReadFile(dir + "/" + file);
    files[file] = {{"bytes", bytes.size()}, {"sha256", Sha256Hex(bytes)}};
  }
  const Json manifest = {
      {"format", "gcvla-package"}, {"version", 1}, {"files", files}};
  WriteFile(dir + "/manifest.json", manifest.dump(2) + "\n");
}

// Writes a good package and returns its directory.
std::string GoodPackage() {
  const std::string dir = UniqueDir();
  EXPECT_TRUE(WriteModelPackage(dir, TinyConfig(), SomeTensors()).ok());
  return dir;
}

TEST(ReadModelPackageTest, RefusesMissingManifest) {
  const std::string dir = GoodPackage();
  std::filesystem::remove(dir + "/manifest.json");
  absl::Status status = ReadModelPackage(dir).status();
  EXPECT_EQ(status.code(), absl::StatusCode::kNotFound);
  EXPECT_THAT(std::string(status.message()),
              StartsWith("manifest.json: cannot read " + dir +
                         "/manifest.json: No such file"));
}

TEST(ReadModelPackageTest, RefusesManifestListingAnotherFile) {
  const std::string dir = GoodPackage();
  Json manifest = Json::parse(ReadFile(dir + "/manifest.json"));
  manifest["files"]["notes.txt"] = manifest["files"]["config.json"];
  WriteFile(dir + "/manifest.json", manifest.dump(2));
  absl::Status status = ReadModelPackage(dir).status();
  EXPECT_EQ(status.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(status.message(),
            "manifest.json: lists unexpected file 'notes.txt'");
}

TEST(ReadModelPackageTest, RefusesTruncatedFileBySize) {
  const std::string dir = GoodPackage();
  const std::string path = dir + "/model.safetensors";
  const std::string bytes = ReadFile(path);
  WriteFile(path, bytes.substr(0, bytes.size() - 4));
  absl::Status status = ReadModelPackage(dir).status();
  EXPECT_EQ(status.code(), absl::StatusCode::kDataLoss);
  EXPECT_EQ(status.message(),
            absl::StrCat("model.safetensors is truncated: ", bytes.size() - 4,
                         " bytes, manifest records ", bytes.size()));
}

TEST(ReadModelPackageTest, RefusesFlippedByteByChecksum) {
  const std::string dir = GoodPackage();
  const std::string path = dir + "/model.safetensors";
  std::string bytes = ReadFile(path);
  const std::string recorded = Sha256Hex(bytes);
  bytes.back() ^= 0x01;  // same size, one bit of the last weight
  WriteFile(path, bytes);
  absl::Status status = ReadModelPackage(dir).status();
  EXPECT_EQ(status.code(), absl::StatusCode::kDataLoss);
  EXPECT_EQ(status.message(),
            absl::StrCat("checksum mismatch for model.safetensors: manifest "
                         "sha256 ",
                         recorded, ", file sha256 ", Sha256Hex(bytes)));
}

TEST(ReadModelPackageTest,
     RefusesTruncatedSafetensorsEvenWithMatchingManifest) {
  const std::string dir = GoodPackage();
  const std::string path = dir + "/model.safetensors";
  const std::string bytes = ReadFile(path);
  WriteFile(path, bytes.substr(0, bytes.size() - 4));
  RewriteManifest(dir);
  absl::Status status = ReadModelPackage(dir).status();
  EXPECT_EQ(status.code(), absl::StatusCode::kInvalidArgument);
  // Layout by name: action_expert.out.bias [0,16), gc.codebook [16,20),
  // vlm...q_proj.weight [20,44); 40 data bytes remain.
  EXPECT_EQ(status.message(),
            "model.safetensors: truncated: tensor "
            "'vlm.blocks.0.attn.q_proj.weight' needs bytes [20, 44) but data "
            "section has 40");
}

TEST(ReadModelPackageTest, RefusesBadHeaderEvenWithMatchingManifest) {
  const std::string dir = GoodPackage();
  const std::string path = dir + "/model.safetensors";
  std::string bytes = ReadFile(path);
  ASSERT_EQ(bytes[8], '{');
  bytes[8] = 'x';
  WriteFile(path, bytes);
  RewriteManifest(dir);
  absl::Status status = ReadModelPackage(dir).status();
  EXPECT_EQ(status.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(status.message(), "model.safetensors: bad header: not valid JSON");
}

TEST(ReadModelPackageTest, ReportsBadConfigWithOneConfigJsonPrefix) {
  const std::string dir = GoodPackage();
  Json config = Json::parse(ReadFile(dir + "/config.json"));
  config["vlm"]["num_heads"] = 5;
  WriteFile(dir + "/config.json", config.dump(2));
  RewriteManifest(dir);
  EXPECT_EQ(ReadModelPackage(dir).status().message(),
            "config.json: vlm.num_heads=5 must divide vlm.hidden_dim=64");
}

// ---------------------------------------------------------------------------
// ValidateTensors

SafetensorsFile FileOf(const std::vector<TensorToWrite>& tensors) {
  absl::StatusOr<SafetensorsFile> file =
      ParseSafetensors(SerializeSafetensors(tensors, {}), "test");
  EXPECT_TRUE(file.ok()) << file.status();
  return file.ok() ? *std::move(file) : SafetensorsFile();
}

std::vector<ExpectedTensor> ExpectedOf(
    const std::vector<TensorToWrite>& tensors) {
  std::vector<ExpectedTensor> expected;
  for (const TensorToWrite& t : tensors) expected.push_back({t.name, t.shape});
  return expected;
}

TEST(ValidateTensorsTest, AcceptsExactMatch) {
  EXPECT_TRUE(
      ValidateTensors(FileOf(SomeTensors()), ExpectedOf(SomeTensors())).ok());
}

TEST(ValidateTensorsTest, ReportsMissingTensorBeforeExtraOne) {
  std::vector<TensorToWrite> tensors = SomeTensors();
  std::vector<ExpectedTensor> expected = ExpectedOf(tensors);
  tensors[0].name = "x";  // q_proj missing and x unexpected
  absl::Status status = ValidateTensors(FileOf(tensors), expected);
  EXPECT_EQ(status.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(status.message(),
            "missing tensor 'vlm.blocks.0.attn.q_proj.weight'");
}

TEST(ValidateTensorsTest, ReportsExtraTensor) {
  std::vector<TensorToWrite> tensors = SomeTensors();
  const std::vector<ExpectedTensor> expected = ExpectedOf(tensors);
  tensors.push_back({"x", {1}, {0.f}});
  EXPECT_EQ(ValidateTensors(FileOf(tensors), expected).message(),
            "unexpected tensor 'x'");
}

TEST(ValidateTensorsTest, ReportsWrongDtype) {
  absl::StatusOr<SafetensorsFile> file = ParseSafetensors(
      MakeFile(R"({"x":{"dtype":"I16","shape":[2],"data_offsets":[0,4]}})",
               std::string(4, '\0')),
      "test");
  ASSERT_TRUE(file.ok()) << file.status();
  const std::vector<ExpectedTensor> expected = {{"x", {2}}};
  EXPECT_EQ(ValidateTensors(*file, expected).message(),
            "tensor 'x' has dtype I16, expected F32, BF16 or F16");
}

TEST(ValidateTensorsTest, ReportsWrongShape) {
  const std::vector<TensorToWrite> tensors = {
      {"x", {4, 3}, std::vector<float>(12, 1.f)}};
  const std::vector<ExpectedTensor> expected = {{"x", {3, 4}}};
  EXPECT_EQ(ValidateTensors(FileOf(tensors), expected).message(),
            "tensor 'x' has shape [4,3], expected [3,4]");
}

TEST(ValidateTensorsTest, ReportsNonFiniteValueWithFlatIndex) {
  std::vector<TensorToWrite> tensors = {
      {"x", {3, 4}, std::vector<float>(12, 1.f)}};
  const std::vector<ExpectedTensor> expected = {{"x", {3, 4}}};
  tensors[0].data[7] = std::numeric_limits<float>::quiet_NaN();
  EXPECT_EQ(ValidateTensors(FileOf(tensors), expected).message(),
            "tensor 'x' has a non-finite value (nan) at flat index 7");
  tensors[0].data[7] = 1.f;
  tensors[0].data[2] = std::numeric_limits<float>::infinity();
  EXPECT_EQ(ValidateTensors(FileOf(tensors), expected).message(),
            "tensor 'x' has a non-finite value (inf) at flat index 2");
  tensors[0].data[2] = -std::numeric_limits<float>::infinity();
  EXPECT_EQ(ValidateTensors(FileOf(tensors), expected).message(),
            "tensor 'x' has a non-finite value (-inf) at flat index 2");
}

// ---------------------------------------------------------------------------
// sha256

TEST(Sha256Test, MatchesKnownDigests) {
  EXPECT_EQ(Sha256Hex(""),
            "e3b0c44298fc1c149afbf4c8996fb92427ae41e4649b934ca495991b7852b855");
  EXPECT_EQ(Sha256Hex("abc"),
            "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad");
  const std::string path = UniqueDir() + ".bin";
  WriteFile(path, "abc");
  EXPECT_EQ(*Sha256FileHex(path), Sha256Hex("abc"));
  EXPECT_EQ(Sha256FileHex(path + ".missing").status().code(),
            absl::StatusCode::kNotFound);
}

}  // namespace
}  // namespace gcvla
