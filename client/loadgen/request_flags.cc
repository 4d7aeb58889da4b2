#include "client/loadgen/request_flags.h"

#include "absl/strings/str_cat.h"
#include "client/policy_client.h"
#include "proto/enum_names.h"

namespace gcvla::loadgen {

absl::StatusOr<v1::Priority> ParsePriorityFlag(absl::string_view text) {
  return ParseWireName<v1::Priority>(text, "--priority");
}

absl::StatusOr<v1::ModelSpec> ParseModelFlag(absl::string_view text) {
  if (text.empty()) return v1::ModelSpec();
  absl::StatusOr<v1::ModelSpec> spec =
      client::PolicyClient::ParseModelSpec(text);
  if (!spec.ok()) {
    // ParseModelSpec names the field "model"; here it is the flag.
    return absl::InvalidArgumentError(
        absl::StrCat("--", spec.status().message()));
  }
  return spec;
}

}  // namespace gcvla::loadgen
