#include "proto/enum_names.h"

#include <gtest/gtest.h>

#include <set>
#include <string>

#include "absl/status/status.h"
#include "absl/strings/match.h"
#include "gcvla/v1/policy.pb.h"

namespace gcvla {
namespace {

const google::protobuf::FileDescriptor& PolicyProto() {
  return *v1::ActRequest::descriptor()->file();
}

TEST(EnumNamesTest, EveryEnumFollowsThePrefixUnspecifiedConvention) {
  ASSERT_GE(PolicyProto().enum_type_count(), 6);
  for (int i = 0; i < PolicyProto().enum_type_count(); ++i) {
    const google::protobuf::EnumDescriptor& e = *PolicyProto().enum_type(i);
    const google::protobuf::EnumValueDescriptor* zero = e.FindValueByNumber(0);
    ASSERT_NE(zero, nullptr) << e.name();
    ASSERT_TRUE(absl::EndsWith(zero->name(), "_UNSPECIFIED")) << e.name();
    const std::string prefix = zero->name().substr(0, zero->name().size() - 11);
    std::set<std::string> names;
    for (int v = 0; v < e.value_count(); ++v) {
      EXPECT_TRUE(absl::StartsWith(e.value(v)->name(), prefix))
          << e.value(v)->name();
      EXPECT_TRUE(names.insert(EnumValueName(e, e.value(v)->number())).second)
          << e.value(v)->name();
    }
  }
}

TEST(EnumNamesTest, NamesAreTheValueNamesWithoutPrefixLowerCased) {
  EXPECT_EQ(WireName(v1::GCRF_MODE_FORCED_ON), "forced_on");
  EXPECT_EQ(WireName(v1::RESIDUAL_PLACEMENT_FIRST_STEP_IMPULSE),
            "first_step_impulse");
  EXPECT_EQ(WireName(v1::READER_MODE_HEAD_SLOTS_ONLY), "head_slots_only");
  EXPECT_EQ(WireName(v1::CAMERA_SLOT_WRIST_LEFT), "wrist_left");
  EXPECT_EQ(WireName(v1::IMAGE_ENCODING_RGB8), "rgb8");
  EXPECT_EQ(WireName(v1::DIAGNOSTICS_LEVEL_FULL), "full");
  EXPECT_EQ(WireName(v1::PRIORITY_HIGH), "high");
  EXPECT_EQ(WireName(v1::GCRF_MODE_UNSPECIFIED), "unspecified");
  EXPECT_EQ(WireName(static_cast<v1::GcrfMode>(9)), "9");
}

TEST(EnumNamesTest, EveryValueParsesBackFromItsName) {
  for (int i = 0; i < PolicyProto().enum_type_count(); ++i) {
    const google::protobuf::EnumDescriptor& e = *PolicyProto().enum_type(i);
    EXPECT_EQ(EnumValueNames(e).size(), size_t(e.value_count() - 1));
    for (const std::string& name : EnumValueNames(e)) {
      const absl::StatusOr<int> value = ParseEnumValueName(e, name, "field");
      ASSERT_TRUE(value.ok()) << value.status();
      EXPECT_NE(*value, 0);
      EXPECT_EQ(EnumValueName(e, *value), name);
    }
  }
}

TEST(EnumNamesTest, UnknownNamesAndUnspecifiedAreRefusedNamingTheField) {
  EXPECT_EQ(ParseWireName<v1::GcrfMode>("on", "--gcrf_mode").status(),
            absl::InvalidArgumentError("--gcrf_mode: unknown value \"on\"; "
                                       "expected one of router, off, "
                                       "forced_on"));
  EXPECT_EQ(ParseWireName<v1::CameraSlot>("unspecified", "slot").status(),
            absl::InvalidArgumentError("slot: unknown value \"unspecified\"; "
                                       "expected one of head, wrist_left, "
                                       "wrist_right"));
  EXPECT_EQ(ParseWireName<v1::ImageEncoding>("RGB8", "--image_encoding")
                .status()
                .code(),
            absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(*ParseWireName<v1::ImageEncoding>("png", "--image_encoding"),
            v1::IMAGE_ENCODING_PNG);
}

}  // namespace
}  // namespace gcvla
