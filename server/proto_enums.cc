#include "server/proto_enums.h"

#include "absl/status/status.h"
#include "absl/strings/str_cat.h"

namespace gcvla {
namespace {

absl::Status UnknownValue(absl::string_view field, int value) {
  return absl::InvalidArgumentError(
      absl::StrCat(field, ": unknown enum value ", value));
}

}  // namespace

absl::StatusOr<GcrfMode> GcrfModeFromProto(int value, absl::string_view field) {
  switch (value) {
    case v1::GCRF_MODE_UNSPECIFIED:
    case v1::GCRF_MODE_ROUTER:
      return GcrfMode::kRouter;
    case v1::GCRF_MODE_OFF:
      return GcrfMode::kOff;
    case v1::GCRF_MODE_FORCED_ON:
      return GcrfMode::kForcedOn;
  }
  return UnknownValue(field, value);
}

absl::StatusOr<ResidualPlacement> PlacementFromProto(int value,
                                                     absl::string_view field) {
  switch (value) {
    case v1::RESIDUAL_PLACEMENT_UNSPECIFIED:
    case v1::RESIDUAL_PLACEMENT_ALL_STEPS:
      return ResidualPlacement::kAllSteps;
    case v1::RESIDUAL_PLACEMENT_TERMINAL_IMPULSE:
      return ResidualPlacement::kTerminalImpulse;
    case v1::RESIDUAL_PLACEMENT_FIRST_STEP_IMPULSE:
      return ResidualPlacement::kFirstStepImpulse;
  }
  return UnknownValue(field, value);
}

absl::StatusOr<ReaderMode> ReaderModeFromProto(int value,
                                               absl::string_view field) {
  switch (value) {
    case v1::READER_MODE_UNSPECIFIED:
    case v1::READER_MODE_FULL:
      return ReaderMode::kFull;
    case v1::READER_MODE_REMOVED:
      return ReaderMode::kRemoved;
    case v1::READER_MODE_HEAD_SLOTS_ONLY:
      return ReaderMode::kHeadSlotsOnly;
    case v1::READER_MODE_WRIST_SLOTS_ONLY:
      return ReaderMode::kWristSlotsOnly;
  }
  return UnknownValue(field, value);
}

absl::StatusOr<v1::DiagnosticsLevel> DiagnosticsLevelFromProto(
    int value, absl::string_view field) {
  switch (value) {
    case v1::DIAGNOSTICS_LEVEL_UNSPECIFIED:
    case v1::DIAGNOSTICS_LEVEL_SUMMARY:
      return v1::DIAGNOSTICS_LEVEL_SUMMARY;
    case v1::DIAGNOSTICS_LEVEL_NONE:
      return v1::DIAGNOSTICS_LEVEL_NONE;
    case v1::DIAGNOSTICS_LEVEL_FULL:
      return v1::DIAGNOSTICS_LEVEL_FULL;
  }
  return UnknownValue(field, value);
}

absl::StatusOr<int> PriorityLevelFromProto(int value, absl::string_view field) {
  switch (value) {
    case v1::PRIORITY_HIGH:
      return 0;
    case v1::PRIORITY_UNSPECIFIED:
    case v1::PRIORITY_NORMAL:
      return 1;
  }
  return UnknownValue(field, value);
}

v1::GcrfMode GcrfModeToProto(GcrfMode mode) {
  switch (mode) {
    case GcrfMode::kRouter:
      return v1::GCRF_MODE_ROUTER;
    case GcrfMode::kOff:
      return v1::GCRF_MODE_OFF;
    case GcrfMode::kForcedOn:
      return v1::GCRF_MODE_FORCED_ON;
  }
  return v1::GCRF_MODE_UNSPECIFIED;
}

v1::ResidualPlacement PlacementToProto(ResidualPlacement placement) {
  switch (placement) {
    case ResidualPlacement::kAllSteps:
      return v1::RESIDUAL_PLACEMENT_ALL_STEPS;
    case ResidualPlacement::kTerminalImpulse:
      return v1::RESIDUAL_PLACEMENT_TERMINAL_IMPULSE;
    case ResidualPlacement::kFirstStepImpulse:
      return v1::RESIDUAL_PLACEMENT_FIRST_STEP_IMPULSE;
  }
  return v1::RESIDUAL_PLACEMENT_UNSPECIFIED;
}

v1::ReaderMode ReaderModeToProto(ReaderMode mode) {
  switch (mode) {
    case ReaderMode::kFull:
      return v1::READER_MODE_FULL;
    case ReaderMode::kRemoved:
      return v1::READER_MODE_REMOVED;
    case ReaderMode::kHeadSlotsOnly:
      return v1::READER_MODE_HEAD_SLOTS_ONLY;
    case ReaderMode::kWristSlotsOnly:
      return v1::READER_MODE_WRIST_SLOTS_ONLY;
  }
  return v1::READER_MODE_UNSPECIFIED;
}

v1::CameraSlot CameraSlotForView(int view) {
  return static_cast<v1::CameraSlot>(v1::CAMERA_SLOT_HEAD + view);
}

}  // namespace gcvla
