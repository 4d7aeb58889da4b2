// Conversions between the gcvla.v1 wire enums and the models/act_types.h
// enums. From the wire, UNSPECIFIED maps to the default the proto documents
// and an unknown value is INVALID_ARGUMENT naming `field`. Stateless.
#ifndef GCVLA_SERVER_PROTO_ENUMS_H_
#define GCVLA_SERVER_PROTO_ENUMS_H_

#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"
#include "gcvla/v1/policy.pb.h"
#include "models/act_types.h"
#include "models/model_config.h"

namespace gcvla {

absl::StatusOr<GcrfMode> GcrfModeFromProto(int value, absl::string_view field);
absl::StatusOr<ResidualPlacement> PlacementFromProto(int value,
                                                     absl::string_view field);
absl::StatusOr<ReaderMode> ReaderModeFromProto(int value,
                                               absl::string_view field);
// Resolves UNSPECIFIED to DIAGNOSTICS_LEVEL_SUMMARY.
absl::StatusOr<v1::DiagnosticsLevel> DiagnosticsLevelFromProto(
    int value, absl::string_view field);
// The scheduler's priority level: 0 = high, 1 = normal (the default).
absl::StatusOr<int> PriorityLevelFromProto(int value, absl::string_view field);

v1::GcrfMode GcrfModeToProto(GcrfMode mode);
v1::ResidualPlacement PlacementToProto(ResidualPlacement placement);
v1::ReaderMode ReaderModeToProto(ReaderMode mode);

// View index 0..kNumViews-1 (head, wrist_left, wrist_right) <-> CameraSlot.
v1::CameraSlot CameraSlotForView(int view);

}  // namespace gcvla

#endif  // GCVLA_SERVER_PROTO_ENUMS_H_
