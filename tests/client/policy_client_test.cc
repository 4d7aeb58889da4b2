#include "client/policy_client.h"

#include <memory>

#include "absl/status/status.h"
#include "absl/time/clock.h"
#include "absl/time/time.h"
#include "gmock/gmock.h"
#include "gtest/gtest.h"
#include "tests/testing/fake_policy_server.h"

namespace gcvla::client {
namespace {

using ::testing::ElementsAre;
using ::testing::HasSubstr;

v1::ActRequest RequestWithState(const std::string& instruction = "") {
  v1::ActRequest request;
  request.set_episode_id("ep-1");
  request.mutable_observation()->set_instruction(instruction);
  request.mutable_observation()->add_state(0.5f);
  request.mutable_options()->set_seed(42);
  return request;
}

class PolicyClientTest : public ::testing::Test {
 protected:
  std::unique_ptr<PolicyClient> MakeClient(int64_t timeout_ms = 5000) {
    PolicyClient::Options options;
    options.address = server_.address();
    options.timeout_ms = timeout_ms;
    absl::StatusOr<std::unique_ptr<PolicyClient>> client =
        PolicyClient::Create(options);
    EXPECT_TRUE(client.ok()) << client.status();
    return *std::move(client);
  }

  testing::FakePolicyServer server_;
};

TEST_F(PolicyClientTest, ActRoundTripEchoesEpisodeSeedAndState) {
  std::unique_ptr<PolicyClient> client = MakeClient();
  v1::ActRequest request = RequestWithState();
  request.mutable_state()->set_blob("ss");

  absl::StatusOr<v1::ActResponse> response = client->Act(request);

  ASSERT_TRUE(response.ok()) << response.status();
  EXPECT_EQ(response->episode_id(), "ep-1");
  EXPECT_EQ(response->step(), 2);
  EXPECT_EQ(response->seed(), 42u);
  EXPECT_EQ(response->next_state().blob(), "sss");
  EXPECT_EQ(server_.last_request().observation().state(0), 0.5f);
}

TEST_F(PolicyClientTest, ServerErrorKeepsCodeAndMessage) {
  std::unique_ptr<PolicyClient> client = MakeClient();
  v1::ActRequest request = RequestWithState();
  request.mutable_observation()->clear_state();

  absl::StatusOr<v1::ActResponse> response = client->Act(request);

  EXPECT_EQ(response.status(),
            absl::InvalidArgumentError("observation.state: expected 8 floats"));
}

TEST_F(PolicyClientTest, SlowServerGivesDeadlineExceeded) {
  std::unique_ptr<PolicyClient> client = MakeClient(/*timeout_ms=*/50);
  const absl::Time start = absl::Now();

  absl::StatusOr<v1::ActResponse> response =
      client->Act(RequestWithState("slow"));

  EXPECT_EQ(response.status().code(), absl::StatusCode::kDeadlineExceeded);
  EXPECT_LT(absl::Now() - start, absl::Seconds(2));
}

TEST_F(PolicyClientTest, GetModelInfoReturnsTheServersInfo) {
  absl::StatusOr<v1::ModelInfo> info = MakeClient()->GetModelInfo();

  ASSERT_TRUE(info.ok()) << info.status();
  EXPECT_EQ(info->config_name(), "fake");
  EXPECT_EQ(info->state_dim(), 8u);
  EXPECT_EQ(info->image_size(), 32u);
}

TEST_F(PolicyClientTest, ReportOutcomeReachesTheServerThroughARetry) {
  std::unique_ptr<PolicyClient> client = MakeClient();
  server_.FailNext(1, grpc::StatusCode::UNAVAILABLE);

  EXPECT_TRUE(client->ReportOutcome("ep-7", true).ok());
  EXPECT_TRUE(client->ReportOutcome("ep-8", false).ok());

  EXPECT_THAT(server_.outcomes(),
              ElementsAre(std::make_pair(std::string("ep-7"), true),
                          std::make_pair(std::string("ep-8"), false)));
  EXPECT_EQ(client->retries(), 1);
}

TEST_F(PolicyClientTest, WaitForServingReturnsOkWhenHealthy) {
  EXPECT_EQ(MakeClient()->WaitForServing(absl::Seconds(5)), absl::OkStatus());
}

TEST_F(PolicyClientTest, WaitForServingTimesOutWhileNotServing) {
  server_.SetServing(false);
  std::unique_ptr<PolicyClient> client = MakeClient();

  const absl::Status status = client->WaitForServing(absl::Milliseconds(200));

  EXPECT_EQ(status.code(), absl::StatusCode::kDeadlineExceeded);
  EXPECT_THAT(status.message(), HasSubstr("not SERVING after 200ms"));
  EXPECT_THAT(status.message(), HasSubstr("health status NOT_SERVING"));
}

TEST_F(PolicyClientTest, WaitForServingSeesTheServerTurnServing) {
  server_.SetServing(false);
  std::unique_ptr<PolicyClient> client = MakeClient();
  ASSERT_EQ(client->WaitForServing(absl::Milliseconds(100)).code(),
            absl::StatusCode::kDeadlineExceeded);
  server_.SetServing(true);

  EXPECT_EQ(client->WaitForServing(absl::Seconds(5)), absl::OkStatus());
}

TEST(PolicyClientCreateTest, RejectsBadOptionsQuotingTheValue) {
  PolicyClient::Options options;
  options.timeout_ms = 0;
  EXPECT_EQ(PolicyClient::Create(options).status(),
            absl::InvalidArgumentError("timeout_ms must be > 0, got 0"));
  options = PolicyClient::Options();
  options.max_message_bytes = -1;
  EXPECT_EQ(
      PolicyClient::Create(options).status(),
      absl::InvalidArgumentError("max_message_bytes must be > 0, got -1"));
  options = PolicyClient::Options();
  options.address = "";
  EXPECT_EQ(PolicyClient::Create(options).status(),
            absl::InvalidArgumentError("address must not be empty"));
}

TEST_F(PolicyClientTest, StreamAnswersInOrderAndEndsAtFirstError) {
  std::unique_ptr<PolicyClient> client = MakeClient();
  std::unique_ptr<ActStream> stream = client->OpenStream();
  v1::ActRequest request = RequestWithState();

  absl::StatusOr<v1::ActResponse> first = stream->Act(request);
  ASSERT_TRUE(first.ok()) << first.status();
  *request.mutable_state() = first->next_state();
  absl::StatusOr<v1::ActResponse> second = stream->Act(request);
  ASSERT_TRUE(second.ok()) << second.status();
  request.mutable_observation()->clear_state();
  absl::StatusOr<v1::ActResponse> bad = stream->Act(request);
  absl::StatusOr<v1::ActResponse> after = stream->Act(RequestWithState());

  EXPECT_EQ(first->step(), 0);
  EXPECT_EQ(second->step(), 1);
  EXPECT_EQ(bad.status(),
            absl::InvalidArgumentError("observation.state: expected 8 floats"));
  EXPECT_EQ(after.status(),
            absl::FailedPreconditionError(
                "stream already ended: INVALID_ARGUMENT: observation.state: "
                "expected 8 floats"));
  EXPECT_EQ(stream->Finish(), bad.status());
  EXPECT_THAT(server_.steps_seen(), ElementsAre(0, 1));
}

TEST_F(PolicyClientTest, StreamFinishesOkAfterACleanEpisode) {
  std::unique_ptr<PolicyClient> client = MakeClient();
  std::unique_ptr<ActStream> stream = client->OpenStream();
  ASSERT_TRUE(stream->Act(RequestWithState()).ok());

  EXPECT_EQ(stream->Finish(), absl::OkStatus());
  EXPECT_TRUE(stream->finished());
  EXPECT_EQ(stream->Finish(), absl::OkStatus());
}

TEST(ParseModelSpecTest, NameOrNameAndVersion) {
  absl::StatusOr<v1::ModelSpec> spec = PolicyClient::ParseModelSpec("arm");
  ASSERT_TRUE(spec.ok()) << spec.status();
  EXPECT_EQ(spec->name(), "arm");
  EXPECT_EQ(spec->version(), 0);
  spec = PolicyClient::ParseModelSpec("arm:12");
  ASSERT_TRUE(spec.ok()) << spec.status();
  EXPECT_EQ(spec->version(), 12);
  for (const char* bad : {"", ":3", "arm:", "arm:0", "arm:-1", "arm:x"}) {
    spec = PolicyClient::ParseModelSpec(bad);
    ASSERT_FALSE(spec.ok()) << bad;
    EXPECT_THAT(spec.status().message(),
                HasSubstr(std::string("model: \"") + bad + "\""));
  }
}

}  // namespace
}  // namespace gcvla::client
