// One table per enum between the gcvla.v1 wire values and what the server
// computes with (models/act_types.h, the scheduler's priority level, the
// view index). The row for *_UNSPECIFIED says what an unset field means,
// the default the proto documents. Names for the wire values come from the
// proto descriptors (proto/enum_names.h). proto_enums_test checks that every
// value of each proto enum has exactly one row, so a value added to the
// proto without a row fails a test, not a request. Stateless.
#ifndef GCVLA_SERVER_PROTO_ENUMS_H_
#define GCVLA_SERVER_PROTO_ENUMS_H_

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/string_view.h"
#include "gcvla/v1/policy.pb.h"
#include "models/act_types.h"

namespace gcvla {

template <typename Proto, typename Value>
struct EnumRow {
  Proto proto;
  Value value;
};

inline constexpr EnumRow<v1::GcrfMode, GcrfMode> kGcrfModeRows[] = {
    {v1::GCRF_MODE_UNSPECIFIED, GcrfMode::kRouter},
    {v1::GCRF_MODE_ROUTER, GcrfMode::kRouter},
    {v1::GCRF_MODE_OFF, GcrfMode::kOff},
    {v1::GCRF_MODE_FORCED_ON, GcrfMode::kForcedOn},
};

inline constexpr EnumRow<v1::ResidualPlacement, ResidualPlacement>
    kPlacementRows[] = {
        {v1::RESIDUAL_PLACEMENT_UNSPECIFIED, ResidualPlacement::kAllSteps},
        {v1::RESIDUAL_PLACEMENT_ALL_STEPS, ResidualPlacement::kAllSteps},
        {v1::RESIDUAL_PLACEMENT_TERMINAL_IMPULSE,
         ResidualPlacement::kTerminalImpulse},
        {v1::RESIDUAL_PLACEMENT_FIRST_STEP_IMPULSE,
         ResidualPlacement::kFirstStepImpulse},
};

inline constexpr EnumRow<v1::ReaderMode, ReaderMode> kReaderModeRows[] = {
    {v1::READER_MODE_UNSPECIFIED, ReaderMode::kFull},
    {v1::READER_MODE_FULL, ReaderMode::kFull},
    {v1::READER_MODE_REMOVED, ReaderMode::kRemoved},
    {v1::READER_MODE_HEAD_SLOTS_ONLY, ReaderMode::kHeadSlotsOnly},
    {v1::READER_MODE_WRIST_SLOTS_ONLY, ReaderMode::kWristSlotsOnly},
};

inline constexpr EnumRow<v1::RtcMode, RtcMode> kRtcModeRows[] = {
    {v1::RTC_MODE_UNSPECIFIED, RtcMode::kOff},
    {v1::RTC_MODE_OFF, RtcMode::kOff},
    {v1::RTC_MODE_GUIDED, RtcMode::kGuided},
    {v1::RTC_MODE_GUIDED_HARD, RtcMode::kGuidedHard},
    {v1::RTC_MODE_PREFIX, RtcMode::kPrefix},
};

// The level the encoder fills in; an unset one is SUMMARY.
inline constexpr EnumRow<v1::DiagnosticsLevel, v1::DiagnosticsLevel>
    kDiagnosticsLevelRows[] = {
        {v1::DIAGNOSTICS_LEVEL_UNSPECIFIED, v1::DIAGNOSTICS_LEVEL_SUMMARY},
        {v1::DIAGNOSTICS_LEVEL_NONE, v1::DIAGNOSTICS_LEVEL_NONE},
        {v1::DIAGNOSTICS_LEVEL_SUMMARY, v1::DIAGNOSTICS_LEVEL_SUMMARY},
        {v1::DIAGNOSTICS_LEVEL_FULL, v1::DIAGNOSTICS_LEVEL_FULL},
};

// The scheduler's priority level: 0 = high, 1 = normal.
inline constexpr EnumRow<v1::Priority, int> kPriorityRows[] = {
    {v1::PRIORITY_UNSPECIFIED, 1},
    {v1::PRIORITY_NORMAL, 1},
    {v1::PRIORITY_HIGH, 0},
};

// The view index 0..kNumViews-1 of each camera slot. No UNSPECIFIED row:
// every image must name its slot.
inline constexpr EnumRow<v1::CameraSlot, int> kCameraSlotRows[] = {
    {v1::CAMERA_SLOT_HEAD, 0},
    {v1::CAMERA_SLOT_WRIST_LEFT, 1},
    {v1::CAMERA_SLOT_WRIST_RIGHT, 2},
};

// The value of wire value `proto`; INVALID_ARGUMENT "<field>: unknown enum
// value <proto>" when no row has it.
template <typename Proto, typename Value, size_t N>
absl::StatusOr<Value> FromProto(const EnumRow<Proto, Value> (&rows)[N],
                                int proto, absl::string_view field) {
  for (const EnumRow<Proto, Value>& row : rows) {
    if (row.proto == proto) return row.value;
  }
  return absl::InvalidArgumentError(
      absl::StrCat(field, ": unknown enum value ", proto));
}

// The wire value that names `value` (never UNSPECIFIED while `value` has a
// row of its own).
template <typename Proto, typename Value, size_t N>
Proto ToProto(const EnumRow<Proto, Value> (&rows)[N], Value value) {
  for (const EnumRow<Proto, Value>& row : rows) {
    if (row.proto != 0 && row.value == value) return row.proto;
  }
  return static_cast<Proto>(0);
}

}  // namespace gcvla

#endif  // GCVLA_SERVER_PROTO_ENUMS_H_
