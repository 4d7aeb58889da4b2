#include "scheduler/batching_policy.h"

#include <string>

#include "absl/status/status.h"
#include "absl/strings/str_format.h"

namespace gcvla {

absl::string_view BatchingPolicyName(BatchingPolicy policy) {
  switch (policy) {
    case BatchingPolicy::kEager:
      return "eager";
    case BatchingPolicy::kFixedDelay:
      return "fixed_delay";
  }
  return "unknown";
}

absl::StatusOr<BatchingPolicy> ParseBatchingPolicy(absl::string_view name) {
  for (BatchingPolicy policy :
       {BatchingPolicy::kEager, BatchingPolicy::kFixedDelay}) {
    if (name == BatchingPolicyName(policy)) return policy;
  }
  return absl::InvalidArgumentError(absl::StrFormat(
      "batching policy must be eager or fixed_delay; got '%s'", name));
}

bool AbslParseFlag(absl::string_view text, BatchingPolicy* policy,
                   std::string* error) {
  absl::StatusOr<BatchingPolicy> parsed = ParseBatchingPolicy(text);
  if (!parsed.ok()) {
    *error = std::string(parsed.status().message());
    return false;
  }
  *policy = *parsed;
  return true;
}

std::string AbslUnparseFlag(BatchingPolicy policy) {
  return std::string(BatchingPolicyName(policy));
}

absl::string_view TimeoutActionName(TimeoutAction action) {
  return action == TimeoutAction::kKeep ? "keep" : "reject";
}

absl::StatusOr<TimeoutAction> ParseTimeoutAction(absl::string_view name) {
  for (TimeoutAction action : {TimeoutAction::kReject, TimeoutAction::kKeep}) {
    if (name == TimeoutActionName(action)) return action;
  }
  return absl::InvalidArgumentError(
      absl::StrFormat("timeout action must be reject or keep; got '%s'", name));
}

bool AbslParseFlag(absl::string_view text, TimeoutAction* action,
                   std::string* error) {
  absl::StatusOr<TimeoutAction> parsed = ParseTimeoutAction(text);
  if (!parsed.ok()) {
    *error = std::string(parsed.status().message());
    return false;
  }
  *action = *parsed;
  return true;
}

std::string AbslUnparseFlag(TimeoutAction action) {
  return std::string(TimeoutActionName(action));
}

}  // namespace gcvla
