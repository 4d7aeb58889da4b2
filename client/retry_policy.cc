#include "client/retry_policy.h"

#include <algorithm>
#include <cmath>
#include <random>

#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"

namespace gcvla::client {
namespace {

// The status gRPC makes up on the client when the peer resets the call
// (HTTP/2 RST_STREAM) instead of answering it: INTERNAL, "Received
// RST_STREAM with error code N". nginx resets a StreamActions stream this
// way when the replica behind it dies after the stream's first response;
// directly, a dead replica gives UNAVAILABLE. The server's own INTERNAL
// answer carries the server's message and is never retried.
constexpr absl::string_view kResetByPeer =
    "Received RST_STREAM with error code ";

// gRPC's RESOURCE_EXHAUSTED for a message over a size limit ("Received
// message larger than max (5242893 vs. 4194304)", "Sent message ..."): the
// same message fails the same way on every replica.
constexpr absl::string_view kTooLarge = "message larger than max";

// The start of the DEADLINE_EXCEEDED a server gives a StreamActions stream
// its client left idle past --stream_idle_timeout_s (server/
// policy_service.cc): the step the client sends next never ran.
constexpr absl::string_view kIdleStreamClosed = "stream idle timeout: ";

// The whole message of the CANCELLED gRPC core gives a call that a
// shutting-down server never handed to a handler (filter_stack_call.cc's
// ExternalUnref; grpc/grpc#41785).
constexpr absl::string_view kDroppedAtShutdown = "CANCELLED";

}  // namespace

absl::Status ValidateRetryPolicy(const RetryPolicy& p) {
  if (p.max_attempts < 1) {
    return absl::InvalidArgumentError(
        absl::StrCat("retry.max_attempts must be >= 1 (1 = no retries), got ",
                     p.max_attempts));
  }
  if (p.initial_backoff < absl::ZeroDuration() ||
      p.max_backoff < absl::ZeroDuration()) {
    return absl::InvalidArgumentError(
        "retry.initial_backoff and retry.max_backoff must be >= 0");
  }
  if (!(p.multiplier >= 1.0) || !std::isfinite(p.multiplier)) {
    return absl::InvalidArgumentError(absl::StrCat(
        "retry.multiplier must be finite and >= 1, got ", p.multiplier));
  }
  if (!(p.jitter >= 0.0 && p.jitter <= 1.0)) {
    return absl::InvalidArgumentError(
        absl::StrCat("retry.jitter must be in [0, 1], got ", p.jitter));
  }
  return absl::OkStatus();
}

bool IsTransportReset(const absl::Status& status) {
  return absl::IsInternal(status) &&
         absl::StartsWith(status.message(), kResetByPeer);
}

bool IsDroppedAtShutdown(const absl::Status& status) {
  return absl::IsCancelled(status) && status.message() == kDroppedAtShutdown;
}

bool IsRetryable(const absl::Status& status) {
  return absl::IsUnavailable(status) ||
         (absl::IsResourceExhausted(status) &&
          !absl::StrContains(status.message(), kTooLarge)) ||
         (absl::IsDeadlineExceeded(status) &&
          absl::StartsWith(status.message(), kIdleStreamClosed)) ||
         IsTransportReset(status) || IsDroppedAtShutdown(status);
}

absl::Duration BackoffBefore(const RetryPolicy& p, int attempt,
                             double unit_random) {
  const double growth = std::pow(p.multiplier, std::max(attempt - 2, 0));
  const absl::Duration base =
      std::min(p.max_backoff, p.initial_backoff * growth);
  return base * (1.0 - p.jitter * unit_random);
}

double UnitRandom() {
  thread_local std::minstd_rand generator{std::random_device{}()};
  return std::uniform_real_distribution<double>(0.0, 1.0)(generator);
}

}  // namespace gcvla::client
