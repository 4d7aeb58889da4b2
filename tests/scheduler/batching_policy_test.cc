#include "scheduler/batching_policy.h"

#include <string>

#include "absl/status/status.h"
#include "gmock/gmock.h"
#include "gtest/gtest.h"

namespace gcvla {
namespace {

using ::testing::HasSubstr;

TEST(BatchingPolicyTest, NamesRoundTrip) {
  for (BatchingPolicy policy :
       {BatchingPolicy::kEager, BatchingPolicy::kFixedDelay}) {
    const absl::StatusOr<BatchingPolicy> parsed =
        ParseBatchingPolicy(BatchingPolicyName(policy));
    ASSERT_TRUE(parsed.ok()) << parsed.status();
    EXPECT_EQ(*parsed, policy);
  }
  EXPECT_EQ(BatchingPolicyName(BatchingPolicy::kEager), "eager");
  EXPECT_EQ(BatchingPolicyName(BatchingPolicy::kFixedDelay), "fixed_delay");
}

TEST(BatchingPolicyTest, BadNameIsInvalidArgumentQuotingIt) {
  for (const std::string bad : {"", "Eager", "fixed-delay", "eager "}) {
    const absl::StatusOr<BatchingPolicy> parsed = ParseBatchingPolicy(bad);
    EXPECT_EQ(parsed.status().code(), absl::StatusCode::kInvalidArgument)
        << bad;
    EXPECT_THAT(parsed.status().message(), HasSubstr("'" + bad + "'"));
    EXPECT_THAT(parsed.status().message(), HasSubstr("eager or fixed_delay"));
  }
}

// What --batching (an ABSL_FLAG of this type) accepts and reports.
TEST(BatchingPolicyTest, FlagParsingUsesTheSameNames) {
  BatchingPolicy policy = BatchingPolicy::kEager;
  std::string error;
  EXPECT_TRUE(AbslParseFlag("fixed_delay", &policy, &error));
  EXPECT_EQ(policy, BatchingPolicy::kFixedDelay);
  EXPECT_EQ(AbslUnparseFlag(policy), "fixed_delay");

  EXPECT_FALSE(AbslParseFlag("sometimes", &policy, &error));
  EXPECT_EQ(policy, BatchingPolicy::kFixedDelay);  // untouched
  EXPECT_THAT(error, HasSubstr("'sometimes'"));
}

TEST(TimeoutActionTest, NamesRoundTripAndABadOneIsQuoted) {
  for (TimeoutAction action : {TimeoutAction::kReject, TimeoutAction::kKeep}) {
    EXPECT_EQ(*ParseTimeoutAction(TimeoutActionName(action)), action);
  }
  const absl::StatusOr<TimeoutAction> bad = ParseTimeoutAction("delay");
  EXPECT_EQ(bad.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(bad.status().message(),
            "timeout action must be reject or keep; got 'delay'");
}

}  // namespace
}  // namespace gcvla
