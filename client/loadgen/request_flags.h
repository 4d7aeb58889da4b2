// What every request of a load names besides its observation, parsed from
// gcvla_loadgen's flags: its priority level (--priority) and the served model
// it asks for (--model). Each error names the flag and quotes the value.
// Stateless and thread-safe.
#ifndef GCVLA_CLIENT_LOADGEN_REQUEST_FLAGS_H_
#define GCVLA_CLIENT_LOADGEN_REQUEST_FLAGS_H_

#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"
#include "gcvla/v1/policy.pb.h"

namespace gcvla::loadgen {

// "normal" or "high" (the wire names, proto/enum_names.h).
absl::StatusOr<v1::Priority> ParsePriorityFlag(absl::string_view text);

// "NAME" or "NAME:VERSION" (VERSION >= 1); "" = unset, the server's default
// model.
absl::StatusOr<v1::ModelSpec> ParseModelFlag(absl::string_view text);

}  // namespace gcvla::loadgen

#endif  // GCVLA_CLIENT_LOADGEN_REQUEST_FLAGS_H_
