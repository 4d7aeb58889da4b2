// What a package's files can do to their reader (issue 28 item 4), one
// trigger each: a symlink out of the root (to /dev/zero), a FIFO, a file
// over its bound, JSON nested a million deep in each of the three parsers,
// and a config whose sizes imply ~10^11 parameters beside small weights.
// Each is refused with a message naming the file, at once (the FIFO test
// fails by timing out if the reader blocks).
#include <sys/stat.h>
#include <unistd.h>

#include <chrono>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <string>

#include "absl/status/status.h"
#include "gmock/gmock.h"
#include "gtest/gtest.h"
#include "models/model_config.h"
#include "models/package/contained_file.h"
#include "models/package/json_depth.h"
#include "models/package/manifest.h"
#include "models/package/model_package.h"
#include "models/package/safetensors.h"
#include "models/package/sha256.h"
#include "nlohmann/json.hpp"

namespace gcvla {
namespace {

namespace fs = std::filesystem;
using ::testing::HasSubstr;

class PackageFilesTest : public ::testing::Test {
 protected:
  void SetUp() override {
    char dir[] = "/tmp/gcvla_package_files_XXXXXX";
    ASSERT_NE(mkdtemp(dir), nullptr);
    root_ = dir;
  }
  void TearDown() override { fs::remove_all(root_); }

  std::string Write(const std::string& name, const std::string& bytes) {
    const std::string path = root_ + "/" + name;
    fs::create_directories(fs::path(path).parent_path());
    std::ofstream(path, std::ios::binary) << bytes;
    return path;
  }

  std::string root_;
};

std::string Nested(size_t depth) {
  return std::string(depth, '[') + std::string(depth, ']');
}

std::string ReadText(const std::string& path) {
  std::ifstream in(path);
  return std::string(std::istreambuf_iterator<char>(in), {});
}

TEST_F(PackageFilesTest, RegularFileInsideTheRootIsRead) {
  const std::string path = Write("a/config.json", "{}");
  absl::StatusOr<std::string> bytes =
      ReadContainedFile(path, root_, 16, "config.json");
  ASSERT_TRUE(bytes.ok()) << bytes.status();
  EXPECT_EQ(*bytes, "{}");
  // A symlink that stays inside the root is followed.
  fs::create_symlink(path, root_ + "/inside.json");
  EXPECT_EQ(*ReadContainedFile(root_ + "/inside.json", root_, 16, "x"), "{}");
}

TEST_F(PackageFilesTest, SymlinkToDevZeroIsRefusedUnread) {
  fs::create_symlink("/dev/zero", root_ + "/manifest.json");
  absl::StatusOr<std::string> bytes = ReadContainedFile(
      root_ + "/manifest.json", root_, 64 << 10, "manifest.json");
  EXPECT_EQ(bytes.status().code(), absl::StatusCode::kFailedPrecondition);
  EXPECT_EQ(bytes.status().message(),
            "manifest.json: " + root_ +
                "/manifest.json resolves to /dev/zero, outside " +
                fs::canonical(root_).string());
}

TEST_F(PackageFilesTest, SymlinkToARegularFileOutsideIsRefused) {
  const std::string outside =
      Write("../gcvla_outside_" + fs::path(root_).filename().string(), "{}");
  fs::create_symlink(outside, root_ + "/config.json");
  absl::StatusOr<std::string> bytes =
      ReadContainedFile(root_ + "/config.json", root_, 16, "config.json");
  fs::remove(outside);
  EXPECT_EQ(bytes.status().code(), absl::StatusCode::kFailedPrecondition);
  EXPECT_THAT(bytes.status().message(), HasSubstr(", outside "));
}

TEST_F(PackageFilesTest, FifoIsRefusedWithoutBlocking) {
  const std::string path = root_ + "/manifest.json";
  ASSERT_EQ(mkfifo(path.c_str(), 0600), 0);
  const auto start = std::chrono::steady_clock::now();
  absl::StatusOr<std::string> bytes =
      ReadContainedFile(path, root_, 64 << 10, "manifest.json");
  EXPECT_LT(std::chrono::steady_clock::now() - start, std::chrono::seconds(1));
  EXPECT_EQ(bytes.status().code(), absl::StatusCode::kFailedPrecondition);
  EXPECT_EQ(bytes.status().message(),
            "manifest.json: " + path + " is a FIFO, not a regular file");
}

TEST_F(PackageFilesTest, DirectoryAndMissingFileAreRefused) {
  fs::create_directories(root_ + "/config.json");
  EXPECT_THAT(
      ReadContainedFile(root_ + "/config.json", root_, 16, "config.json")
          .status()
          .message(),
      HasSubstr("is a directory, not a regular file"));
  EXPECT_EQ(ReadContainedFile(root_ + "/none", root_, 16, "x").status().code(),
            absl::StatusCode::kNotFound);
}

TEST_F(PackageFilesTest, FileOverItsBoundIsRefusedBeforeItIsRead) {
  const std::string path = Write("version_policy", std::string(5000, 'a'));
  absl::StatusOr<ContainedFile> file =
      ContainedFile::Open(path, root_, "version_policy");
  ASSERT_TRUE(file.ok()) << file.status();
  EXPECT_EQ(file->size_bytes(), 5000u);
  EXPECT_EQ(file->Read(4096).status().message(),
            "version_policy: " + path +
                " holds 5000 bytes, more than the 4096 allowed");
}

TEST(JsonDepthTest, AMillionLevelsAreRefusedByEveryParser) {
  const std::string deep = Nested(1000000);
  EXPECT_EQ(CheckJsonDepth(deep, 32, "x").message(),
            "x: nested deeper than 32 levels");
  EXPECT_EQ(ParseManifest(deep).status().message(),
            "manifest.json: nested deeper than 32 levels");
  EXPECT_EQ(ParseManifest("{\"format\": " + deep + "}").status().message(),
            "manifest.json: nested deeper than 32 levels");
  EXPECT_EQ(ModelConfig::FromJson(deep).status().message(),
            "config.json: nested deeper than 32 levels");
  // A safetensors file whose header is that text.
  std::string file(8, '\0');
  const uint64_t header_bytes = deep.size();
  std::memcpy(file.data(), &header_bytes, 8);
  EXPECT_EQ(
      ParseSafetensors(file + deep, "model.safetensors").status().message(),
      "model.safetensors: bad header: nested deeper than 32 levels");
}

TEST(JsonDepthTest, DepthIsCountedOutsideStringsOnly) {
  EXPECT_TRUE(CheckJsonDepth(Nested(32), 32, "x").ok());
  EXPECT_FALSE(CheckJsonDepth(Nested(33), 32, "x").ok());
  EXPECT_TRUE(CheckJsonDepth("{\"a\": \"" + Nested(100) + "\"}", 32, "x").ok());
  EXPECT_TRUE(CheckJsonDepth("not json", 32, "x").ok());  // the parser's job
}

// tiny's config with every size at the largest value FromJson accepts.
std::string LargestSizesConfig() {
  nlohmann::json c = nlohmann::json::parse(
      ReadText(std::string(GCVLA_SOURCE_DIR) + "/models/configs/tiny.json"));
  c["vlm"] = {{"hidden_dim", 8192},
              {"num_heads", 128},
              {"mlp_dim", 32768},
              {"backbone_layers", 128},
              {"gc_layers", 128}};
  c["action_expert"] = {{"hidden_dim", 8192},
                        {"num_heads", 128},
                        {"mlp_dim", 32768},
                        {"layers", 128}};
  c["gc"] = {{"codebook_size", 65536}, {"codebook_dim", 4096}};
  c["gcrf"]["hidden_dim"] = 8192;
  c["gcrf"]["context_part_dim"] = 4096;
  return c.dump();
}

TEST_F(PackageFilesTest, LargestSizesConfigIsRefusedBeforeTheWeightsAreRead) {
  const std::string config = LargestSizesConfig();
  absl::StatusOr<ModelConfig> parsed = ModelConfig::FromJson(config);
  ASSERT_TRUE(parsed.ok()) << parsed.status();
  const uint64_t parameters = parsed->ParameterCount();
  EXPECT_GT(parameters, uint64_t{100'000'000'000});
  // The weights: a FIFO, so reading them would fail differently (and a
  // reader that opened it for reading would block): refused first.
  const std::string weights = "small weights";
  Write("pkg/config.json", config);
  ASSERT_EQ(mkfifo((root_ + "/pkg/model.safetensors").c_str(), 0600), 0);
  Write("pkg/manifest.json", ManifestJson(config, weights));
  absl::StatusOr<ModelPackage> package = ReadModelPackage(root_ + "/pkg");
  EXPECT_EQ(package.status().code(), absl::StatusCode::kResourceExhausted);
  EXPECT_EQ(package.status().message(),
            "config.json: its sizes imply " + std::to_string(parameters) +
                " parameters (" + std::to_string(parameters * 4) +
                " bytes of F32 weights), more than max_model_bytes=" +
                std::to_string(uint64_t{2} << 30));
  // Within a budget that allows them, the package reads, and the loader's
  // check before it builds any module finds 13 bytes of weights for them.
  fs::remove(root_ + "/pkg/model.safetensors");
  const std::string no_tensors = SerializeSafetensors({}, {});
  Write("pkg/model.safetensors", no_tensors);
  Write("pkg/manifest.json", ManifestJson(config, no_tensors));
  PackageReadOptions options;
  options.max_model_bytes = ~uint64_t{0} / 2;
  absl::StatusOr<ModelPackage> read = ReadModelPackage(root_ + "/pkg", options);
  ASSERT_TRUE(read.ok()) << read.status();
  EXPECT_EQ(CheckWeightsHoldConfig(*read).message(),
            "model.safetensors: holds 0 tensor values, but config.json "
            "implies " +
                std::to_string(parameters) + " parameters");
}

TEST_F(PackageFilesTest, WeightsRecordedLargerThanTheBudgetAreNotRead) {
  const std::string config =
      ReadText(std::string(GCVLA_SOURCE_DIR) + "/models/configs/tiny.json");
  Write("pkg/config.json", config);
  ASSERT_EQ(mkfifo((root_ + "/pkg/model.safetensors").c_str(), 0600), 0);
  Write("pkg/manifest.json",
        "{\"format\": \"gcvla-package\", \"version\": 1, \"files\": {"
        "\"config.json\": {\"bytes\": " +
            std::to_string(config.size()) + ", \"sha256\": \"" +
            Sha256Hex(config) +
            "\"}, \"model.safetensors\": {\"bytes\": 9000000000, "
            "\"sha256\": \"" +
            std::string(64, 'a') + "\"}}}");
  EXPECT_EQ(ReadModelPackage(root_ + "/pkg").status().message(),
            "manifest.json: records 9000000000 bytes for model.safetensors, "
            "more than max_model_bytes=2147483648 and a header can take "
            "(2247483656)");
}

TEST_F(PackageFilesTest, ManifestSizeIsComparedBeforeTheFileIsRead) {
  const std::string config =
      ReadText(std::string(GCVLA_SOURCE_DIR) + "/models/configs/tiny.json");
  Write("pkg/config.json", config + " ");  // one byte more than recorded
  Write("pkg/model.safetensors", "x");
  Write("pkg/manifest.json", ManifestJson(config, "x"));
  EXPECT_EQ(ReadModelPackage(root_ + "/pkg").status().message(),
            "config.json has " + std::to_string(config.size() + 1) +
                " bytes, manifest records " + std::to_string(config.size()));
  // A manifest recording a config larger than any config may be.
  Write("pkg/manifest.json",
        "{\"format\": \"gcvla-package\", \"version\": 1, \"files\": {"
        "\"config.json\": {\"bytes\": 2000000, \"sha256\": \"" +
            std::string(64, 'a') +
            "\"}, \"model.safetensors\": {\"bytes\": 1, \"sha256\": \"" +
            std::string(64, 'a') + "\"}}}");
  EXPECT_EQ(ReadModelPackage(root_ + "/pkg").status().message(),
            "manifest.json: records 2000000 bytes for config.json, more than "
            "the 1048576 allowed");
}

TEST_F(PackageFilesTest, PackageFilesMustLieInsideTheRepositoryRoot) {
  fs::create_directories(root_ + "/repo/arm/1");
  fs::create_symlink("/dev/zero", root_ + "/repo/arm/1/manifest.json");
  PackageReadOptions options;
  options.root = root_ + "/repo";
  EXPECT_THAT(
      ReadModelPackage(root_ + "/repo/arm/1", options).status().message(),
      HasSubstr("manifest.json: " + root_ +
                "/repo/arm/1/manifest.json resolves to /dev/zero, "
                "outside "));
}

}  // namespace
}  // namespace gcvla
