#include "client/episode.h"

#include <memory>

#include "absl/status/status.h"
#include "gmock/gmock.h"
#include "gtest/gtest.h"
#include "tests/testing/fake_policy_server.h"

namespace gcvla::client {
namespace {

using ::testing::ElementsAre;

v1::Observation GoodObservation() {
  v1::Observation observation;
  observation.set_instruction("stack the cups");
  for (int i = 0; i < 8; ++i) observation.add_state(0.f);
  return observation;
}

class EpisodeTest : public ::testing::TestWithParam<Episode::Transport> {
 protected:
  void SetUp() override {
    PolicyClient::Options options;
    options.address = server_.address();
    absl::StatusOr<std::unique_ptr<PolicyClient>> client =
        PolicyClient::Create(options);
    ASSERT_TRUE(client.ok()) << client.status();
    client_ = *std::move(client);
  }

  testing::FakePolicyServer server_;
  std::unique_ptr<PolicyClient> client_;
};

TEST_P(EpisodeTest, CarriesStateOverFiveSteps) {
  Episode episode(client_.get(), "ep-carry", GetParam());

  for (int i = 0; i < 5; ++i) {
    absl::StatusOr<v1::ActResponse> response = episode.Step(GoodObservation());
    ASSERT_TRUE(response.ok()) << response.status();
    EXPECT_EQ(response->step(), i);
    EXPECT_EQ(episode.step(), i + 1);
  }

  EXPECT_THAT(server_.steps_seen(), ElementsAre(0, 1, 2, 3, 4));
  EXPECT_EQ(server_.last_request().episode_id(), "ep-carry");
  EXPECT_EQ(server_.last_request().state().blob(), "ssss");
  EXPECT_EQ(episode.Finish(), absl::OkStatus());
  EXPECT_EQ(server_.streams_opened(),
            GetParam() == Episode::Transport::kStream ? 1 : 0);
}

TEST_P(EpisodeTest, ResetRestartsAtStepZero) {
  Episode episode(client_.get(), "ep-reset", GetParam());
  ASSERT_TRUE(episode.Step(GoodObservation()).ok());
  ASSERT_TRUE(episode.Step(GoodObservation()).ok());

  episode.Reset();
  EXPECT_EQ(episode.step(), 0);
  absl::StatusOr<v1::ActResponse> response = episode.Step(GoodObservation());

  ASSERT_TRUE(response.ok()) << response.status();
  EXPECT_EQ(response->step(), 0);
  EXPECT_EQ(response->next_state().blob(), "s");
  EXPECT_THAT(server_.steps_seen(), ElementsAre(0, 1, 0));
}

TEST_P(EpisodeTest, FailedStepChangesNothingAndTheEpisodeGoesOn) {
  Episode episode(client_.get(), "ep-error", GetParam());
  ASSERT_TRUE(episode.Step(GoodObservation()).ok());

  absl::StatusOr<v1::ActResponse> bad = episode.Step(v1::Observation());
  absl::StatusOr<v1::ActResponse> next = episode.Step(GoodObservation());

  EXPECT_EQ(bad.status(),
            absl::InvalidArgumentError("observation.state: expected 8 floats"));
  ASSERT_TRUE(next.ok()) << next.status();
  EXPECT_EQ(next->step(), 1);
  EXPECT_EQ(episode.step(), 2);
  EXPECT_THAT(server_.steps_seen(), ElementsAre(0, 1));
}

TEST_P(EpisodeTest, OverrideReplacesDefaultOptionsForOneStep) {
  v1::ActOptions defaults;
  defaults.set_seed(7);
  defaults.set_gcrf_mode(v1::GCRF_MODE_OFF);
  Episode episode(client_.get(), "ep-options", GetParam(), defaults);
  v1::ActOptions override_options;
  override_options.set_seed(9);

  ASSERT_TRUE(episode.Step(GoodObservation(), &override_options).ok());
  const v1::ActRequest overridden = server_.last_request();
  ASSERT_TRUE(episode.Step(GoodObservation()).ok());
  const v1::ActRequest defaulted = server_.last_request();

  EXPECT_EQ(overridden.options().seed(), 9u);
  EXPECT_EQ(overridden.options().gcrf_mode(), v1::GCRF_MODE_UNSPECIFIED);
  EXPECT_EQ(defaulted.options().seed(), 7u);
  EXPECT_EQ(defaulted.options().gcrf_mode(), v1::GCRF_MODE_OFF);
}

TEST_P(EpisodeTest, RtcOptionsTravelAndRtcTimingReplacesOnlySAndD) {
  v1::ActOptions defaults;
  defaults.set_seed(7);
  v1::RtcOptions* rtc = defaults.mutable_rtc();
  rtc->set_mode(v1::RTC_MODE_GUIDED_HARD);
  rtc->set_executed_steps(5);
  rtc->set_delay_steps(2);
  rtc->set_max_guidance_weight(2.5f);
  Episode episode(client_.get(), "ep-rtc", GetParam(), defaults);

  ASSERT_TRUE(episode.Step(GoodObservation()).ok());
  const v1::RtcOptions first = server_.last_request().options().rtc();
  ASSERT_TRUE(episode.StepWithRtcTiming(GoodObservation(), 4, 1).ok());
  const v1::ActRequest timed = server_.last_request();

  EXPECT_EQ(first.mode(), v1::RTC_MODE_GUIDED_HARD);
  EXPECT_EQ(first.executed_steps(), 5u);
  EXPECT_EQ(first.delay_steps(), 2u);
  EXPECT_EQ(first.max_guidance_weight(), 2.5f);
  EXPECT_EQ(timed.options().rtc().mode(), v1::RTC_MODE_GUIDED_HARD);
  EXPECT_EQ(timed.options().rtc().executed_steps(), 4u);
  EXPECT_EQ(timed.options().rtc().delay_steps(), 1u);
  EXPECT_EQ(timed.options().rtc().max_guidance_weight(), 2.5f);
  EXPECT_EQ(timed.options().seed(), 7u);
  // It is a step like any other: the state goes on.
  EXPECT_EQ(timed.state().blob(), "s");
  EXPECT_EQ(episode.step(), 2);
}

TEST_P(EpisodeTest, UnavailableStepIsRetriedWithTheSameState) {
  Episode episode(client_.get(), "ep-retry", GetParam());
  ASSERT_TRUE(episode.Step(GoodObservation()).ok());
  server_.FailNext(2, grpc::StatusCode::UNAVAILABLE);

  absl::StatusOr<v1::ActResponse> response = episode.Step(GoodObservation());

  ASSERT_TRUE(response.ok()) << response.status();
  EXPECT_EQ(response->step(), 1);
  EXPECT_EQ(server_.last_request().state().blob(), "s");
  EXPECT_THAT(server_.steps_seen(), ElementsAre(0, 1));
  EXPECT_EQ(client_->retries(), 2);
  // A failed stream step ends its stream: each retry opened a new one.
  EXPECT_EQ(server_.streams_opened(),
            GetParam() == Episode::Transport::kStream ? 3 : 0);
}

TEST_P(EpisodeTest, RetriesStopAtMaxAttempts) {
  Episode episode(client_.get(), "ep-give-up", GetParam());
  server_.FailNext(100, grpc::StatusCode::UNAVAILABLE);

  absl::StatusOr<v1::ActResponse> response = episode.Step(GoodObservation());

  EXPECT_EQ(response.status(), absl::UnavailableError("injected failure"));
  EXPECT_EQ(client_->retries(), RetryPolicy().max_attempts - 1);
  EXPECT_EQ(episode.step(), 0);
}

TEST_P(EpisodeTest, NoRetriesWithOneAttempt) {
  PolicyClient::Options options;
  options.address = server_.address();
  options.retry.max_attempts = 1;
  absl::StatusOr<std::unique_ptr<PolicyClient>> client =
      PolicyClient::Create(options);
  ASSERT_TRUE(client.ok()) << client.status();
  Episode episode(client->get(), "ep-once", GetParam());
  server_.FailNext(1, grpc::StatusCode::RESOURCE_EXHAUSTED);

  absl::StatusOr<v1::ActResponse> first = episode.Step(GoodObservation());
  absl::StatusOr<v1::ActResponse> second = episode.Step(GoodObservation());

  EXPECT_EQ(first.status(), absl::ResourceExhaustedError("injected failure"));
  ASSERT_TRUE(second.ok()) << second.status();
  EXPECT_EQ(second->step(), 0);
  EXPECT_EQ((*client)->retries(), 0);
}

INSTANTIATE_TEST_SUITE_P(
    Transports, EpisodeTest,
    ::testing::Values(Episode::Transport::kUnary, Episode::Transport::kStream),
    [](const ::testing::TestParamInfo<Episode::Transport>& info) {
      return info.param == Episode::Transport::kUnary ? "Unary" : "Stream";
    });

}  // namespace
}  // namespace gcvla::client
