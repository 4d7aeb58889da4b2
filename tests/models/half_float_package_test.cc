// BF16 and F16 weights in packages: the 16-bit conversions
// (models/package/half_float.h), the safetensors reader widening them, the
// writer rounding to them, and the refusals (a wrong byte length names the
// tensor; a value the dtype cannot hold is refused naming tensor and index).
#include <cmath>
#include <cstring>
#include <fstream>
#include <limits>
#include <sstream>
#include <string>
#include <vector>

#include "gmock/gmock.h"
#include "gtest/gtest.h"
#include "models/package/half_float.h"
#include "models/package/model_package.h"
#include "models/package/safetensors.h"

namespace gcvla {
namespace {

using ::testing::ElementsAre;
using ::testing::HasSubstr;

std::string MakeFile(const std::string& header, const std::string& data) {
  std::string out(8, '\0');
  const uint64_t size = header.size();
  std::memcpy(out.data(), &size, 8);
  return out + header + data;
}

std::string U16Bytes(std::vector<uint16_t> values) {
  return std::string(reinterpret_cast<const char*>(values.data()),
                     values.size() * sizeof(uint16_t));
}

ModelConfig TinyConfig() {
  std::ifstream in(std::string(GCVLA_SOURCE_DIR) + "/models/configs/tiny.json");
  std::ostringstream text;
  text << in.rdbuf();
  absl::StatusOr<ModelConfig> config = ModelConfig::FromJson(text.str());
  EXPECT_TRUE(config.ok()) << config.status();
  return config.ok() ? *config : ModelConfig();
}

SafetensorsFile Parse(const std::string& bytes) {
  absl::StatusOr<SafetensorsFile> file = ParseSafetensors(bytes, "w");
  EXPECT_TRUE(file.ok()) << file.status();
  return file.ok() ? *file : SafetensorsFile();
}

TEST(HalfFloatTest, WidensKnownBitPatterns) {
  EXPECT_EQ(Bf16BitsToFloat(0x3f80), 1.0f);
  EXPECT_EQ(Bf16BitsToFloat(0xc040), -3.0f);
  EXPECT_EQ(Bf16BitsToFloat(0x3f81), 1.0f + 1.0f / 128);  // 7 stored bits
  EXPECT_EQ(F16BitsToFloat(0x3c00), 1.0f);
  EXPECT_EQ(F16BitsToFloat(0xc200), -3.0f);
  EXPECT_EQ(F16BitsToFloat(0x7bff), 65504.0f);               // largest finite
  EXPECT_EQ(F16BitsToFloat(0x0001), std::ldexp(1.0f, -24));  // subnormal
  EXPECT_EQ(F16BitsToFloat(0x8000), 0.0f);
  EXPECT_TRUE(std::signbit(F16BitsToFloat(0x8000)));
  EXPECT_EQ(F16BitsToFloat(0x7c00), std::numeric_limits<float>::infinity());
  EXPECT_TRUE(std::isnan(F16BitsToFloat(0x7e00)));
  EXPECT_TRUE(std::isnan(Bf16BitsToFloat(0x7fc0)));
}

TEST(HalfFloatTest, NarrowsToNearestEven) {
  // 1 + 2^-8 lies halfway between bf16 1 and 1 + 2^-7: ties to even (1).
  EXPECT_EQ(FloatToBf16Bits(1.0f + std::ldexp(1.0f, -8)), 0x3f80);
  // 1 + 3 * 2^-8 is halfway between 1 + 2^-7 and 1 + 2^-6: even is 1 + 2^-6.
  EXPECT_EQ(FloatToBf16Bits(1.0f + 3 * std::ldexp(1.0f, -8)), 0x3f82);
  EXPECT_EQ(FloatToBf16Bits(1.0f + std::ldexp(1.0f, -8) + 1e-6f), 0x3f81);
  EXPECT_EQ(FloatToF16Bits(1.0f + std::ldexp(1.0f, -11)), 0x3c00);
  EXPECT_EQ(FloatToF16Bits(1.0f + 3 * std::ldexp(1.0f, -11)), 0x3c02);
  EXPECT_EQ(FloatToF16Bits(65504.0f), 0x7bff);
  EXPECT_EQ(FloatToF16Bits(65519.0f), 0x7bff);
  EXPECT_EQ(FloatToF16Bits(65520.0f), 0x7c00);  // the tie rounds to inf
  EXPECT_EQ(FloatToF16Bits(-std::ldexp(1.0f, -24)), 0x8001);
  EXPECT_EQ(FloatToF16Bits(std::ldexp(1.0f, -26)), 0x0000);
  EXPECT_TRUE(std::isnan(Bf16BitsToFloat(
      FloatToBf16Bits(std::numeric_limits<float>::quiet_NaN()))));
  EXPECT_TRUE(std::isnan(
      F16BitsToFloat(FloatToF16Bits(std::numeric_limits<float>::quiet_NaN()))));
}

TEST(HalfFloatTest, EveryF16RoundTripsThroughFloat) {
  for (uint32_t bits = 0; bits < 0x10000; ++bits) {
    const float value = F16BitsToFloat(uint16_t(bits));
    if (std::isnan(value)) continue;
    ASSERT_EQ(FloatToF16Bits(value), bits) << std::hex << bits;
    const float bf16 = Bf16BitsToFloat(uint16_t(bits));
    if (std::isnan(bf16)) continue;
    ASSERT_EQ(FloatToBf16Bits(bf16), bits) << std::hex << bits;
  }
}

TEST(SafetensorsHalfTest, ReadsBf16AndF16TensorsWidened) {
  const SafetensorsFile file = Parse(
      MakeFile(R"({"a":{"dtype":"BF16","shape":[2],"data_offsets":[0,4]},)"
               R"("b":{"dtype":"F16","shape":[1,2],"data_offsets":[4,8]}})",
               U16Bytes({0x3f80, 0xc040, 0x3c00, 0xc200})));
  EXPECT_THAT(file.ToF32(*file.Find("a")), ElementsAre(1.0f, -3.0f));
  EXPECT_THAT(file.ToF32(*file.Find("b")), ElementsAre(1.0f, -3.0f));
  EXPECT_TRUE(file.F32(*file.Find("a")).empty());  // F32() is F32 only
}

TEST(SafetensorsHalfTest, WrongByteLengthNamesTheTensor) {
  absl::StatusOr<SafetensorsFile> file =
      ParseSafetensors(MakeFile(R"({"vlm.w":{"dtype":"BF16","shape":[3],)"
                                R"("data_offsets":[0,4]}})",
                                U16Bytes({1, 2})),
                       "w.safetensors");
  EXPECT_EQ(file.status().message(),
            "w.safetensors: tensor 'vlm.w' has 4 bytes but shape [3] of BF16 "
            "needs 3 x 2");
  file = ParseSafetensors(MakeFile(R"({"x":{"dtype":"F16","shape":[2],)"
                                   R"("data_offsets":[0,6]}})",
                                   U16Bytes({1, 2, 3})),
                          "w.safetensors");
  EXPECT_EQ(file.status().message(),
            "w.safetensors: tensor 'x' has 6 bytes but shape [2] of F16 "
            "needs 2 x 2");
}

TEST(SafetensorsHalfTest, WriterRoundsToTheTensorsDtype) {
  const float third = 1.0f / 3;
  const std::vector<TensorToWrite> tensors = {
      {"a", {2}, {third, -2.5f}, "BF16"},
      {"b", {2}, {third, 1e-7f}, "F16"},
      {"c", {1}, {third}, "F32"}};
  const SafetensorsFile file = Parse(SerializeSafetensors(tensors, {}));
  EXPECT_EQ(file.Find("a")->dtype, "BF16");
  EXPECT_EQ(file.Find("a")->end - file.Find("a")->begin, 4u);
  EXPECT_THAT(file.ToF32(*file.Find("a")),
              ElementsAre(Bf16BitsToFloat(FloatToBf16Bits(third)), -2.5f));
  EXPECT_THAT(file.ToF32(*file.Find("b")),
              ElementsAre(F16BitsToFloat(FloatToF16Bits(third)),
                          F16BitsToFloat(FloatToF16Bits(1e-7f))));
  EXPECT_THAT(file.ToF32(*file.Find("c")), ElementsAre(third));
  // bf16 keeps 8 significant bits: |x - bf16(x)| <= 2^-9 |x|.
  EXPECT_LE(std::fabs(file.ToF32(*file.Find("a"))[0] - third),
            std::ldexp(third, -9));
}

TEST(SafetensorsHalfTest, ValidationTakesHalfTensorsAndFindsNonFinite) {
  const std::vector<ExpectedTensor> expected = {{"x", {3}}};
  const SafetensorsFile ok =
      Parse(SerializeSafetensors({{"x", {3}, {1.f, 2.f, 3.f}, "BF16"}}, {}));
  EXPECT_TRUE(ValidateTensors(ok, expected).ok());
  const SafetensorsFile nan = Parse(
      MakeFile(R"({"x":{"dtype":"F16","shape":[3],"data_offsets":[0,6]}})",
               U16Bytes({0x3c00, 0x3c00, 0xfc00})));
  EXPECT_EQ(ValidateTensors(nan, expected).message(),
            "tensor 'x' has a non-finite value (-inf) at flat index 2");
}

TEST(SafetensorsHalfTest, PackageWriterRefusesValuesTheDtypeCannotHold) {
  const std::string dir = testing::TempDir() + "/gcvla_half_refused";
  absl::Status s = WriteModelPackage(
      dir, TinyConfig(), {{"gcrf.value.fc1.weight", {2}, {1.f, 7e4f}, "F16"}});
  EXPECT_THAT(s.message(), HasSubstr("tensor 'gcrf.value.fc1.weight' value "
                                     "70000 at flat index 1 overflows F16"));
  s = WriteModelPackage(dir, TinyConfig(), {{"x", {1}, {1.f}, "F64"}});
  EXPECT_THAT(s.message(), HasSubstr("tensor 'x' has dtype 'F64', expected "
                                     "F32, BF16 or F16"));
}

}  // namespace
}  // namespace gcvla
