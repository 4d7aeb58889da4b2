// PolicyClient over several replicas (a balanced channel): calls spread
// round robin, a replica that is not SERVING is skipped, and one that goes
// away mid-run costs no call (the retry lands on another).
#include <memory>
#include <vector>

#include "absl/strings/str_cat.h"
#include "absl/time/clock.h"
#include "absl/time/time.h"
#include "client/episode.h"
#include "client/policy_client.h"
#include "gtest/gtest.h"
#include "tests/testing/fake_policy_server.h"

namespace gcvla::client {
namespace {

v1::ActRequest Request() {
  v1::ActRequest request;
  request.set_episode_id("ep-balanced");
  request.mutable_observation()->add_state(0.f);
  request.mutable_state()->set_blob("s");
  return request;
}

class BalancedClientTest : public ::testing::Test {
 protected:
  void SetUp() override {
    for (int i = 0; i < 2; ++i) {
      replicas_.push_back(std::make_unique<testing::FakePolicyServer>());
    }
    PolicyClient::Options options;
    options.address =
        absl::StrCat(replicas_[0]->address(), ",", replicas_[1]->address());
    absl::StatusOr<std::unique_ptr<PolicyClient>> client =
        PolicyClient::Create(options);
    ASSERT_TRUE(client.ok()) << client.status();
    client_ = *std::move(client);
    ASSERT_TRUE(client_->target().balanced);
    ASSERT_TRUE(client_->WaitForServing(absl::Seconds(10)).ok());
  }

  size_t Answered(int replica) const {
    return replicas_[replica]->steps_seen().size();
  }

  // Calls Act until `calls` in a row leave replica `idle`'s count alone, or
  // `give_up` passes; true in the first case. Every call must succeed.
  bool ReachesOnlyTheOther(int idle, int calls, absl::Duration give_up) {
    const absl::Time stop = absl::Now() + give_up;
    int in_a_row = 0;
    while (in_a_row < calls && absl::Now() < stop) {
      const size_t before = Answered(idle);
      absl::StatusOr<v1::ActResponse> response = client_->Act(Request());
      EXPECT_TRUE(response.ok()) << response.status();
      in_a_row = Answered(idle) == before ? in_a_row + 1 : 0;
    }
    return in_a_row >= calls;
  }

  std::vector<std::unique_ptr<testing::FakePolicyServer>> replicas_;
  std::unique_ptr<PolicyClient> client_;
};

TEST_F(BalancedClientTest, CallsSpreadOverEveryReplica) {
  // WaitForServing returns once one replica is READY; the other may still
  // be connecting (slowly under a sanitizer). Round robin reaches it once
  // it is READY: call until both have answered.
  const absl::Time give_up = absl::Now() + absl::Seconds(60);
  while ((Answered(0) == 0 || Answered(1) == 0) && absl::Now() < give_up) {
    absl::StatusOr<v1::ActResponse> response = client_->Act(Request());
    ASSERT_TRUE(response.ok()) << response.status();
  }
  ASSERT_GT(Answered(0), 0u);
  ASSERT_GT(Answered(1), 0u);
  // Both READY: the next 20 calls spread round robin.
  const size_t before[2] = {Answered(0), Answered(1)};
  for (int i = 0; i < 20; ++i) {
    absl::StatusOr<v1::ActResponse> response = client_->Act(Request());
    ASSERT_TRUE(response.ok()) << response.status();
  }
  EXPECT_GE(Answered(0) - before[0], 5u);
  EXPECT_GE(Answered(1) - before[1], 5u);
  EXPECT_EQ(Answered(0) - before[0] + Answered(1) - before[1], 20u);
}

TEST_F(BalancedClientTest, ReplicaThatIsNotServingIsSkippedUntilItIsBack) {
  replicas_[0]->SetServing(false);
  EXPECT_TRUE(ReachesOnlyTheOther(0, 30, absl::Seconds(20)));

  replicas_[0]->SetServing(true);
  EXPECT_TRUE(ReachesOnlyTheOther(1, 1, absl::Seconds(20)))
      << "replica 0 never got a call again after it was SERVING";
}

TEST_F(BalancedClientTest, ReplicaGoneMidRunCostsNoCall) {
  for (int i = 0; i < 10; ++i) ASSERT_TRUE(client_->Act(Request()).ok());
  replicas_[0].reset();

  for (int i = 0; i < 30; ++i) {
    absl::StatusOr<v1::ActResponse> response = client_->Act(Request());
    ASSERT_TRUE(response.ok()) << i << ": " << response.status();
  }
  EXPECT_GE(Answered(1), 30u);
}

TEST_F(BalancedClientTest, StreamEpisodeMovesToTheOtherReplica) {
  Episode episode(client_.get(), "ep-stream", Episode::Transport::kStream);
  v1::Observation observation;
  observation.add_state(0.f);
  ASSERT_TRUE(episode.Step(observation).ok());
  const int holder = replicas_[0]->streams_opened() == 1 ? 0 : 1;
  ASSERT_EQ(replicas_[holder]->streams_opened(), 1);
  // The holder drains: new calls avoid it, and its open stream's next step
  // is refused, as a draining gcvla_server refuses it.
  replicas_[holder]->SetServing(false);
  ASSERT_TRUE(ReachesOnlyTheOther(holder, 10, absl::Seconds(20)));
  replicas_[holder]->FailNext(1, grpc::StatusCode::UNAVAILABLE);

  for (int step = 1; step < 6; ++step) {
    absl::StatusOr<v1::ActResponse> response = episode.Step(observation);
    ASSERT_TRUE(response.ok()) << step << ": " << response.status();
    EXPECT_EQ(response->step(), step);
  }
  EXPECT_EQ(replicas_[1 - holder]->streams_opened(), 1);
}

TEST(BalancedDnsTargetTest, DnsNameIsBalancedAndServes) {
  testing::FakePolicyServer server;
  PolicyClient::Options options;
  // localhost resolves to 127.0.0.1 (and perhaps ::1, where nothing
  // listens: round robin uses the address that answers).
  options.address =
      absl::StrCat("dns:///localhost:",
                   server.address().substr(server.address().rfind(':') + 1));
  absl::StatusOr<std::unique_ptr<PolicyClient>> client =
      PolicyClient::Create(options);
  ASSERT_TRUE(client.ok()) << client.status();
  EXPECT_TRUE((*client)->target().balanced);
  ASSERT_TRUE((*client)->WaitForServing(absl::Seconds(10)).ok());
  for (int i = 0; i < 5; ++i) {
    absl::StatusOr<v1::ActResponse> response = (*client)->Act(Request());
    ASSERT_TRUE(response.ok()) << response.status();
  }
  EXPECT_EQ(server.steps_seen().size(), 5u);
}

}  // namespace
}  // namespace gcvla::client
