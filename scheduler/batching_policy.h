#ifndef GCVLA_SCHEDULER_BATCHING_POLICY_H_
#define GCVLA_SCHEDULER_BATCHING_POLICY_H_

#include <string>

#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"

namespace gcvla {

// When BatchScheduler closes a batch (BatchScheduler::Options::policy).
//   kEager: a free worker takes what is queued at once, up to
//     max_batch_size; tasks that arrive while every worker is busy queue up
//     and form the next batch. max_queue_delay_us is not used.
//   kFixedDelay: a batch closes when max_batch_size tasks are queued or the
//     oldest queued task has waited max_queue_delay_us.
enum class BatchingPolicy { kEager, kFixedDelay };

// "eager" or "fixed_delay": the names --batching takes.
absl::string_view BatchingPolicyName(BatchingPolicy policy);

// The policy `name` names (as BatchingPolicyName() writes it);
// INVALID_ARGUMENT quoting `name` and the accepted names otherwise.
absl::StatusOr<BatchingPolicy> ParseBatchingPolicy(absl::string_view name);

// For ABSL_FLAG(gcvla::BatchingPolicy, ...): the same names and messages.
bool AbslParseFlag(absl::string_view text, BatchingPolicy* policy,
                   std::string* error);
std::string AbslUnparseFlag(BatchingPolicy policy);

// What happens to a task that has waited its level's queue timeout
// (SharedBatchScheduler::LevelOptions): kReject drops it
// (DEADLINE_EXCEEDED); kKeep keeps it until its own deadline, behind the
// tasks of its level still within the timeout (Triton's DELAY).
enum class TimeoutAction { kReject, kKeep };

// "reject" or "keep"; the parse quotes a bad name and the accepted ones.
absl::string_view TimeoutActionName(TimeoutAction action);
absl::StatusOr<TimeoutAction> ParseTimeoutAction(absl::string_view name);
bool AbslParseFlag(absl::string_view text, TimeoutAction* action,
                   std::string* error);
std::string AbslUnparseFlag(TimeoutAction action);

}  // namespace gcvla

#endif  // GCVLA_SCHEDULER_BATCHING_POLICY_H_
