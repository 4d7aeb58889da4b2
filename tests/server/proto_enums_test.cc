#include "server/proto_enums.h"

#include <gtest/gtest.h>

#include <set>

#include "absl/status/status.h"
#include "proto/enum_names.h"

namespace gcvla {
namespace {

// Every value of the proto enum has exactly one row, and every row names a
// value the proto has.
template <typename Proto, typename Value, size_t N>
void ExpectOneRowPerProtoValue(const EnumRow<Proto, Value> (&rows)[N],
                               bool has_unspecified_row) {
  const google::protobuf::EnumDescriptor& e =
      *google::protobuf::GetEnumDescriptor<Proto>();
  std::multiset<int> in_rows;
  for (const EnumRow<Proto, Value>& row : rows) {
    in_rows.insert(row.proto);
    EXPECT_NE(e.FindValueByNumber(row.proto), nullptr)
        << e.name() << " has no value " << row.proto;
  }
  for (int i = 0; i < e.value_count(); ++i) {
    const int number = e.value(i)->number();
    const size_t expected = number == 0 && !has_unspecified_row ? 0 : 1;
    EXPECT_EQ(in_rows.count(number), expected) << e.value(i)->name();
  }
}

// Each named value maps to a value that maps back to it.
template <typename Proto, typename Value, size_t N>
void ExpectRoundTrip(const EnumRow<Proto, Value> (&rows)[N]) {
  for (const EnumRow<Proto, Value>& row : rows) {
    if (row.proto == 0) continue;
    const absl::StatusOr<Value> value = FromProto(rows, row.proto, "f");
    ASSERT_TRUE(value.ok());
    EXPECT_EQ(ToProto(rows, *value), row.proto);
  }
}

TEST(ProtoEnumsTest, EveryProtoValueHasExactlyOneRow) {
  ExpectOneRowPerProtoValue(kGcrfModeRows, true);
  ExpectOneRowPerProtoValue(kPlacementRows, true);
  ExpectOneRowPerProtoValue(kReaderModeRows, true);
  ExpectOneRowPerProtoValue(kRtcModeRows, true);
  ExpectOneRowPerProtoValue(kDiagnosticsLevelRows, true);
  ExpectOneRowPerProtoValue(kPriorityRows, true);
  ExpectOneRowPerProtoValue(kCameraSlotRows, false);
}

TEST(ProtoEnumsTest, NamedValuesRoundTrip) {
  ExpectRoundTrip(kGcrfModeRows);
  ExpectRoundTrip(kPlacementRows);
  ExpectRoundTrip(kReaderModeRows);
  ExpectRoundTrip(kRtcModeRows);
  ExpectRoundTrip(kDiagnosticsLevelRows);
  ExpectRoundTrip(kPriorityRows);
  ExpectRoundTrip(kCameraSlotRows);
}

TEST(ProtoEnumsTest, UnspecifiedMeansTheDefaultTheProtoDocuments) {
  EXPECT_EQ(*FromProto(kGcrfModeRows, v1::GCRF_MODE_UNSPECIFIED, "f"),
            GcrfMode::kRouter);
  EXPECT_EQ(*FromProto(kPlacementRows, v1::RESIDUAL_PLACEMENT_UNSPECIFIED, "f"),
            ResidualPlacement::kAllSteps);
  EXPECT_EQ(*FromProto(kReaderModeRows, v1::READER_MODE_UNSPECIFIED, "f"),
            ReaderMode::kFull);
  EXPECT_EQ(*FromProto(kRtcModeRows, v1::RTC_MODE_UNSPECIFIED, "f"),
            RtcMode::kOff);
  EXPECT_EQ(
      *FromProto(kDiagnosticsLevelRows, v1::DIAGNOSTICS_LEVEL_UNSPECIFIED, "f"),
      v1::DIAGNOSTICS_LEVEL_SUMMARY);
  EXPECT_EQ(*FromProto(kPriorityRows, v1::PRIORITY_UNSPECIFIED, "f"),
            *FromProto(kPriorityRows, v1::PRIORITY_NORMAL, "f"));
  EXPECT_LT(*FromProto(kPriorityRows, v1::PRIORITY_HIGH, "f"),
            *FromProto(kPriorityRows, v1::PRIORITY_NORMAL, "f"));
}

TEST(ProtoEnumsTest, UnknownValueIsInvalidArgumentNamingTheField) {
  EXPECT_EQ(
      FromProto(kReaderModeRows, 9, "options.reader_mode").status(),
      absl::InvalidArgumentError("options.reader_mode: unknown enum value 9"));
  EXPECT_EQ(FromProto(kCameraSlotRows, v1::CAMERA_SLOT_UNSPECIFIED, "slot")
                .status()
                .code(),
            absl::StatusCode::kInvalidArgument);
}

TEST(ProtoEnumsTest, ViewIndicesFollowTheModelsViewOrder) {
  for (int view = 0; view < kNumViews; ++view) {
    EXPECT_EQ(WireName(ToProto(kCameraSlotRows, view)), kViewNames[view]);
  }
}

}  // namespace
}  // namespace gcvla
