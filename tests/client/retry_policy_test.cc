#include "client/retry_policy.h"

#include <functional>

#include "absl/status/status.h"
#include "absl/time/clock.h"
#include "gmock/gmock.h"
#include "gtest/gtest.h"

namespace gcvla::client {
namespace {

using ::testing::HasSubstr;

// No pauses, so the tests never sleep.
RetryPolicy Immediate(int max_attempts) {
  RetryPolicy policy;
  policy.max_attempts = max_attempts;
  policy.initial_backoff = absl::ZeroDuration();
  policy.max_backoff = absl::ZeroDuration();
  return policy;
}

// An attempt that fails with `failures[i]` on try i, then succeeds.
std::function<absl::StatusOr<int>()> FailingThen(
    std::vector<absl::Status> failures, int* tries) {
  return [failures = std::move(failures), tries]() -> absl::StatusOr<int> {
    const int i = (*tries)++;
    if (i < static_cast<int>(failures.size())) return failures[i];
    return i;
  };
}

TEST(RetryPolicyTest, BackoffGrowsToItsCapAndJitterOnlyShortensIt) {
  RetryPolicy p;  // 50 ms, x2, at most 1 s, jitter 0.2
  EXPECT_EQ(BackoffBefore(p, 2, 0.0), absl::Milliseconds(50));
  EXPECT_EQ(BackoffBefore(p, 3, 0.0), absl::Milliseconds(100));
  EXPECT_EQ(BackoffBefore(p, 4, 0.0), absl::Milliseconds(200));
  EXPECT_EQ(BackoffBefore(p, 40, 0.0), absl::Seconds(1));
  EXPECT_EQ(BackoffBefore(p, 2, 0.5), absl::Milliseconds(45));
}

TEST(RetryPolicyTest, ValidationNamesTheField) {
  RetryPolicy p;
  p.max_attempts = 0;
  EXPECT_THAT(ValidateRetryPolicy(p).message(),
              HasSubstr("retry.max_attempts"));
  p = RetryPolicy();
  p.multiplier = 0.5;
  EXPECT_THAT(ValidateRetryPolicy(p).message(), HasSubstr("retry.multiplier"));
  p = RetryPolicy();
  p.jitter = 2;
  EXPECT_THAT(ValidateRetryPolicy(p).message(), HasSubstr("retry.jitter"));
  p = RetryPolicy();
  p.initial_backoff = -absl::Seconds(1);
  EXPECT_THAT(ValidateRetryPolicy(p).message(),
              HasSubstr("retry.initial_backoff"));
  EXPECT_TRUE(ValidateRetryPolicy(RetryPolicy()).ok());
}

TEST(RetryPolicyTest, UnavailableAndResourceExhaustedAreRetriedUntilOk) {
  int tries = 0;
  int retries = 0;
  absl::StatusOr<int> result = CallWithRetries<int>(
      Immediate(5), absl::InfiniteFuture(),
      FailingThen({absl::UnavailableError("replica died"),
                   absl::ResourceExhaustedError("queue full")},
                  &tries),
      &retries);
  ASSERT_TRUE(result.ok()) << result.status();
  EXPECT_EQ(*result, 2);
  EXPECT_EQ(tries, 3);
  EXPECT_EQ(retries, 2);
}

TEST(RetryPolicyTest, OtherStatusesAreTheAnswer) {
  for (const absl::Status& status :
       {absl::InvalidArgumentError("state"), absl::DeadlineExceededError("x"),
        absl::InternalError("model"), absl::FailedPreconditionError("key")}) {
    int tries = 0;
    absl::StatusOr<int> result =
        CallWithRetries<int>(Immediate(5), absl::InfiniteFuture(),
                             FailingThen({status}, &tries), nullptr);
    EXPECT_EQ(result.status(), status);
    EXPECT_EQ(tries, 1) << status;
  }
}

TEST(RetryPolicyTest, ACallResetByAProxyIsRetriedButNotTheServersInternal) {
  EXPECT_TRUE(IsRetryable(
      absl::InternalError("Received RST_STREAM with error code 2")));
  EXPECT_TRUE(IsTransportReset(
      absl::InternalError("Received RST_STREAM with error code 1")));
  EXPECT_FALSE(IsRetryable(absl::InternalError(
      "model produced a non-finite action at row 3 (not sent)")));
  EXPECT_FALSE(IsRetryable(
      absl::CancelledError("Received RST_STREAM with error code 8")));
}

TEST(RetryPolicyTest, ACallDroppedByAShuttingDownServerIsRetried) {
  EXPECT_TRUE(IsDroppedAtShutdown(absl::CancelledError("CANCELLED")));
  EXPECT_TRUE(IsRetryable(absl::CancelledError("CANCELLED")));
  // Cancelled by anything else (the caller, a handler's own answer).
  EXPECT_FALSE(IsRetryable(absl::CancelledError("Cancelled")));
  EXPECT_FALSE(IsRetryable(absl::CancelledError("")));
  EXPECT_FALSE(IsRetryable(absl::CancelledError("CANCELLED by the robot")));
  EXPECT_FALSE(IsRetryable(absl::InternalError("CANCELLED")));
}

TEST(RetryPolicyTest, AMessageOverTheSizeLimitIsNotRetried) {
  EXPECT_TRUE(IsRetryable(absl::ResourceExhaustedError(
      "queue full: 256 requests waiting; retry later")));
  EXPECT_FALSE(IsRetryable(absl::ResourceExhaustedError(
      "Received message larger than max (5242893 vs. 4194304)")));
  EXPECT_FALSE(IsRetryable(absl::ResourceExhaustedError(
      "Sent message larger than max (5242893 vs. 4194304)")));
}

TEST(RetryPolicyTest, StopsAtMaxAttemptsWithTheLastStatus) {
  int tries = 0;
  int retries = 0;
  absl::StatusOr<int> result = CallWithRetries<int>(
      Immediate(3), absl::InfiniteFuture(),
      FailingThen({absl::UnavailableError("1"), absl::UnavailableError("2"),
                   absl::UnavailableError("3"), absl::UnavailableError("4")},
                  &tries),
      &retries);
  EXPECT_EQ(result.status(), absl::UnavailableError("3"));
  EXPECT_EQ(tries, 3);
  EXPECT_EQ(retries, 2);
}

TEST(RetryPolicyTest, NeverPausesPastTheDeadline) {
  RetryPolicy p;
  p.initial_backoff = absl::Hours(1);
  p.max_backoff = absl::Hours(1);
  int tries = 0;
  const absl::Time start = absl::Now();
  absl::StatusOr<int> result = CallWithRetries<int>(
      p, start + absl::Minutes(1),
      FailingThen({absl::UnavailableError("down")}, &tries), nullptr);
  EXPECT_EQ(result.status(), absl::UnavailableError("down"));
  EXPECT_EQ(tries, 1);
  EXPECT_LT(absl::Now() - start, absl::Minutes(1));
}

}  // namespace
}  // namespace gcvla::client
