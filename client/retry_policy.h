#ifndef GCVLA_CLIENT_RETRY_POLICY_H_
#define GCVLA_CLIENT_RETRY_POLICY_H_

#include <functional>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/time/clock.h"
#include "absl/time/time.h"

namespace gcvla::client {

// How a failed call is tried again; the same policy and defaults as the
// Python client's RetryPolicy. A retry is safe: the server keeps no episode
// memory, so the same request (the same EpisodeState) gives the same answer
// on any replica. Only UNAVAILABLE (no replica reachable, a connection
// dropped mid-call, a draining replica), RESOURCE_EXHAUSTED (a full queue;
// not a message over a size limit, which every replica refuses), a stream
// the server closed as idle (DEADLINE_EXCEEDED "stream idle timeout: ..."),
// a call reset by a proxy (IsTransportReset) and a call a shutting-down
// server dropped before it ran (IsDroppedAtShutdown) are retried; every
// other status is the answer.
struct RetryPolicy {
  // Tries in all, the first included; 1 = no retries.
  int max_attempts = 5;
  // The pause before try k (k >= 2) is initial_backoff * multiplier^(k-2),
  // at most max_backoff, times a random factor in [1 - jitter, 1].
  absl::Duration initial_backoff = absl::Milliseconds(50);
  absl::Duration max_backoff = absl::Seconds(1);
  double multiplier = 2.0;
  double jitter = 0.2;
};

// INVALID_ARGUMENT naming the field of `policy` at fault, else OK.
absl::Status ValidateRetryPolicy(const RetryPolicy& policy);

// INTERNAL "Received RST_STREAM with error code N": gRPC's status for a
// call the peer (a proxy whose replica died) reset instead of answering.
bool IsTransportReset(const absl::Status& status);

// CANCELLED "CANCELLED": gRPC's status for a call that reached a server
// whose Shutdown had begun before any handler took the call
// (grpc/grpc#41785). It never ran. Behind a proxy that keeps sending a
// draining replica calls (nginx), some arrive in that window. This client
// cancels a call only when it abandons it, and never retries those.
bool IsDroppedAtShutdown(const absl::Status& status);

bool IsRetryable(const absl::Status& status);

// The pause before try `attempt` (>= 2); `unit_random` in [0, 1) draws the
// jitter.
absl::Duration BackoffBefore(const RetryPolicy& policy, int attempt,
                             double unit_random);

// Runs `attempt` until it returns OK or a status that is not retryable, the
// policy's tries are used up, or the pause before the next try would end at
// or past `deadline`; returns the last result. Adds the retries made (tries
// after the first) to *retries when it is not null.
template <typename T>
absl::StatusOr<T> CallWithRetries(
    const RetryPolicy& policy, absl::Time deadline,
    const std::function<absl::StatusOr<T>()>& attempt, int* retries);

// ---- implementation --------------------------------------------------

// A uniform draw in [0, 1) from a per-thread generator.
double UnitRandom();

template <typename T>
absl::StatusOr<T> CallWithRetries(
    const RetryPolicy& policy, absl::Time deadline,
    const std::function<absl::StatusOr<T>()>& attempt, int* retries) {
  for (int tries = 1;; ++tries) {
    absl::StatusOr<T> result = attempt();
    if (result.ok() || !IsRetryable(result.status()) ||
        tries >= policy.max_attempts) {
      return result;
    }
    const absl::Duration pause = BackoffBefore(policy, tries + 1, UnitRandom());
    if (absl::Now() + pause >= deadline) return result;
    absl::SleepFor(pause);
    if (retries != nullptr) ++*retries;
  }
}

}  // namespace gcvla::client

#endif  // GCVLA_CLIENT_RETRY_POLICY_H_
