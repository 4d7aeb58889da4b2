#include "client/retry_policy.h"

#include <functional>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "absl/strings/match.h"
#include "absl/time/clock.h"
#include "gmock/gmock.h"
#include "gtest/gtest.h"
#include "tests/testing/golden_file.h"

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

// ---- tests/golden/retry_classification.json (the Python client reads it
// too: tests/python/test_golden_client_rules.py) ----------------------------

const nlohmann::json& Golden() {
  static const nlohmann::json* golden =
      new nlohmann::json(testing_util::ReadGolden("retry_classification.json"));
  return *golden;
}

// The code named as gRPC and absl both spell it ("UNAVAILABLE").
absl::StatusCode CodeNamed(const std::string& name) {
  for (int code = 0; code <= 16; ++code) {
    if (absl::StatusCodeToString(static_cast<absl::StatusCode>(code)) == name) {
      return static_cast<absl::StatusCode>(code);
    }
  }
  ADD_FAILURE() << "no status code named " << name;
  return absl::StatusCode::kUnknown;
}

// The golden defaults with `fields` changed (seconds for the *_s fields).
RetryPolicy PolicyWith(const nlohmann::json& fields) {
  nlohmann::json merged = Golden().at("policy");
  merged.update(fields);
  RetryPolicy p;
  p.max_attempts = merged.at("max_attempts").get<int>();
  p.initial_backoff =
      absl::Seconds(merged.at("initial_backoff_s").get<double>());
  p.max_backoff = absl::Seconds(merged.at("max_backoff_s").get<double>());
  p.multiplier = merged.at("multiplier").get<double>();
  p.jitter = merged.at("jitter").get<double>();
  return p;
}

TEST(RetryPolicyGoldenTest, EachStatusIsClassifiedAsTheGoldenFileSays) {
  ASSERT_FALSE(Golden().at("statuses").empty());
  for (const nlohmann::json& c : Golden().at("statuses")) {
    const absl::Status status(CodeNamed(c.at("code").get<std::string>()),
                              c.at("message").get<std::string>());
    SCOPED_TRACE(status.ToString() + " (" + c.at("why").get<std::string>() +
                 ")");
    EXPECT_EQ(IsRetryable(status), c.at("retryable").get<bool>());
    EXPECT_EQ(IsTransportReset(status), c.at("transport_reset").get<bool>());
    EXPECT_EQ(IsDroppedAtShutdown(status),
              c.at("dropped_at_shutdown").get<bool>());
  }
}

TEST(RetryPolicyGoldenTest, TheDefaultPolicyIsTheGoldenOne) {
  const RetryPolicy golden = PolicyWith(nlohmann::json::object());
  const RetryPolicy defaults;
  EXPECT_EQ(defaults.max_attempts, golden.max_attempts);
  EXPECT_EQ(defaults.initial_backoff, golden.initial_backoff);
  EXPECT_EQ(defaults.max_backoff, golden.max_backoff);
  EXPECT_EQ(defaults.multiplier, golden.multiplier);
  EXPECT_EQ(defaults.jitter, golden.jitter);
}

TEST(RetryPolicyGoldenTest, EachPauseIsTheGoldenOne) {
  ASSERT_FALSE(Golden().at("backoff").empty());
  for (const nlohmann::json& c : Golden().at("backoff")) {
    SCOPED_TRACE(c.dump());
    const absl::Duration pause =
        BackoffBefore(PolicyWith(c.at("policy")), c.at("before_try").get<int>(),
                      c.at("unit_random").get<double>());
    EXPECT_NEAR(absl::ToDoubleSeconds(pause), c.at("pause_s").get<double>(),
                1e-9);
  }
}

TEST(RetryPolicyGoldenTest, ValidationTakesTheValidAndNamesTheField) {
  for (const nlohmann::json& fields : Golden().at("valid_policies")) {
    EXPECT_TRUE(ValidateRetryPolicy(PolicyWith(fields)).ok()) << fields;
  }
  ASSERT_FALSE(Golden().at("invalid_policies").empty());
  for (const nlohmann::json& c : Golden().at("invalid_policies")) {
    std::string field = c.at("field").get<std::string>();
    if (absl::EndsWith(field, "_s")) field.resize(field.size() - 2);
    const absl::Status status = ValidateRetryPolicy(PolicyWith(c.at("policy")));
    EXPECT_EQ(status.code(), absl::StatusCode::kInvalidArgument) << c;
    EXPECT_THAT(status.message(), HasSubstr("retry." + field)) << c;
  }
}

// ---- the retry loop -----------------------------------------------------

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
