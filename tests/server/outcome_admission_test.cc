// ReportOutcome's two guards, on times the test chooses: OutcomeAdmission's
// per-tenant rate bound, and EpisodeOwners, which tenants ran which
// episode ids (bounded, least recently used forgotten first).
#include "server/outcome_admission.h"

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <string>

#include "server/episode_owners.h"

namespace gcvla {
namespace {

using ::testing::HasSubstr;

const absl::Time kT0 = absl::FromUnixSeconds(1750000000);

TEST(OutcomeAdmissionTest, ABurstThenTheRatePerTenant) {
  OutcomeAdmission admission({/*per_tenant_per_second=*/10, /*burst=*/3});
  for (int i = 0; i < 3; ++i) EXPECT_TRUE(admission.Admit("lab", kT0).ok());
  const absl::Status refused = admission.Admit("lab", kT0);
  EXPECT_EQ(refused.code(), absl::StatusCode::kResourceExhausted);
  EXPECT_THAT(std::string(refused.message()),
              HasSubstr("more than 10 reports a second from this tenant"));
  // Another tenant has its own bucket.
  EXPECT_TRUE(admission.Admit("other", kT0).ok());
  // 10 a second: one more after 100 ms, not two.
  const absl::Time later = kT0 + absl::Milliseconds(100);
  EXPECT_TRUE(admission.Admit("lab", later).ok());
  EXPECT_FALSE(admission.Admit("lab", later).ok());
  // A quiet spell refills to the burst, not beyond.
  const absl::Time quiet = kT0 + absl::Seconds(60);
  for (int i = 0; i < 3; ++i) EXPECT_TRUE(admission.Admit("lab", quiet).ok());
  EXPECT_FALSE(admission.Admit("lab", quiet).ok());
}

TEST(OutcomeAdmissionTest, AFloodIsRefusedWhateverItsLength) {
  OutcomeAdmission admission({/*per_tenant_per_second=*/50});
  int admitted = 0;
  for (int i = 0; i < 100000; ++i) {
    admitted += admission.Admit("flood", kT0 + absl::Microseconds(i)).ok();
  }
  // A burst of one second's worth, then 50 a second for the 99.999 ms the
  // flood lasts: 4 more (the fifth is due at 100 ms).
  EXPECT_EQ(admitted, 50 + 4);
}

TEST(OutcomeAdmissionTest, TenantsBeyondMaxTenantsShareOneBucket) {
  OutcomeAdmission::Options options;
  options.per_tenant_per_second = 1;
  options.max_tenants = 1;
  OutcomeAdmission admission(options);
  EXPECT_TRUE(admission.Admit("a", kT0).ok());
  EXPECT_TRUE(admission.Admit("b", kT0).ok());   // the shared bucket
  EXPECT_FALSE(admission.Admit("c", kT0).ok());  // shares b's
}

TEST(OutcomeAdmissionTest, OptionsOutOfRangeAreNamed) {
  OutcomeAdmission::Options options;
  options.per_tenant_per_second = 0;
  EXPECT_THAT(std::string(options.Validate().message()),
              HasSubstr("--report_outcomes_per_second_per_tenant must be a "
                        "finite number > 0, got 0"));
  options.per_tenant_per_second = 1;
  options.max_tenants = 0;
  EXPECT_FALSE(options.Validate().ok());
}

TEST(EpisodeOwnersTest, ATenantRanItsEpisodesAndOnlyThose) {
  EpisodeOwners owners(16);
  owners.Record("lab", "ep-1");
  EXPECT_EQ(owners.Check("lab", "ep-1"), EpisodeOwners::Verdict::kRan);
  EXPECT_EQ(owners.Check("mallory", "ep-1"),
            EpisodeOwners::Verdict::kRanByOthers);
  EXPECT_EQ(owners.Check("mallory", "ep-2"), EpisodeOwners::Verdict::kUnknown);
  // Two tenants may run the same id: each ran its own.
  owners.Record("mallory", "ep-1");
  EXPECT_EQ(owners.Check("mallory", "ep-1"), EpisodeOwners::Verdict::kRan);
  EXPECT_EQ(owners.Check("lab", "ep-1"), EpisodeOwners::Verdict::kRan);
  owners.Record("lab", "ep-1");  // again: still one pair
  EXPECT_EQ(owners.size(), 2u);
}

TEST(EpisodeOwnersTest, TheLeastRecentlyUsedPairIsForgottenFirst) {
  EpisodeOwners owners(2);
  owners.Record("lab", "a");
  owners.Record("lab", "b");
  owners.Record("lab", "a");  // a is the more recent now
  owners.Record("other", "c");
  EXPECT_EQ(owners.size(), 2u);
  EXPECT_EQ(owners.Check("lab", "a"), EpisodeOwners::Verdict::kRan);
  // b was forgotten: unknown, so an honest late report is still accepted.
  EXPECT_EQ(owners.Check("lab", "b"), EpisodeOwners::Verdict::kUnknown);
  EXPECT_EQ(owners.Check("x", "b"), EpisodeOwners::Verdict::kUnknown);
  EXPECT_EQ(owners.Check("lab", "c"), EpisodeOwners::Verdict::kRanByOthers);
  for (int i = 0; i < 1000; ++i) owners.Record("t", std::to_string(i));
  EXPECT_EQ(owners.size(), 2u);  // bounded whatever the ids
}

}  // namespace
}  // namespace gcvla
