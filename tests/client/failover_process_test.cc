// Failover across real gcvla_server replicas (issue 14 item 5), client-side
// balancing: three replicas sharing one state key, one PolicyClient over all
// three (or nginx in front of them, deploy/nginx/gcvla-grpc.conf), 16
// episodes of 30 steps (half unary, half streamed). One replica is killed
// with SIGKILL, or drained with SIGTERM, a third of the way in: every episode
// still answers every step once, in order, and its actions equal a run of
// the same episodes against a single replica. (The Python client gets the
// same checks in tests/python/test_failover.py.)
#include <sys/stat.h>
#include <sys/wait.h>

#include <atomic>
#include <cstdio>
#include <fstream>
#include <functional>
#include <memory>
#include <sstream>
#include <string>
#include <thread>
#include <vector>

#include "absl/status/status.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"
#include "absl/time/clock.h"
#include "absl/time/time.h"
#include "client/episode.h"
#include "client/observation_builder.h"
#include "client/policy_client.h"
#include "gtest/gtest.h"
#include "tests/testing/nginx_process.h"
#include "tests/testing/raw_http.h"
#include "tests/testing/server_process.h"

namespace gcvla::client {
namespace {

using testing_util::ServerProcess;

constexpr int kEpisodes = 16;
constexpr int kSteps = 30;
constexpr int kReplicas = 3;
// Batch composition changes float rounding, never more than this.
constexpr float kActionTolerance = 1e-4f;

// What one episode saw: the step of each answer, and its actions.
struct EpisodeRecord {
  std::vector<int64_t> steps;
  std::vector<std::vector<float>> actions;
  absl::Status error;
};

// The observation of (episode, step): fixed in advance, so every run of an
// episode sends the same requests (open loop).
v1::Observation ObservationAt(const v1::ModelInfo& info, int episode,
                              int step) {
  v1::Observation observation;
  observation.set_instruction("put the cup on the plate");
  for (int view = 0; view < info.camera_slots_size(); ++view) {
    absl::StatusOr<v1::CameraImage> image = MakeCameraImage(
        SyntheticSceneImage(info.image_size(), episode * kSteps + step, view),
        info.camera_slots(view), v1::IMAGE_ENCODING_RGB8);
    *observation.add_images() = *std::move(image);
  }
  for (uint32_t i = 0; i < info.state_dim(); ++i) {
    observation.add_state(0.01f * static_cast<float>((episode + i + step) % 7));
  }
  return observation;
}

// Runs every episode on its own thread through `client`. When the
// `disrupt_at`-th step (over all episodes) is answered, `disrupt` runs on a
// thread of its own while the episodes go on.
std::vector<EpisodeRecord> RunEpisodes(PolicyClient* client,
                                       const v1::ModelInfo& info,
                                       int disrupt_at,
                                       const std::function<void()>& disrupt) {
  std::vector<EpisodeRecord> records(kEpisodes);
  std::atomic<int> answered{0};
  std::thread disruption;
  std::atomic<bool> disrupted{false};
  std::vector<std::thread> threads;
  for (int e = 0; e < kEpisodes; ++e) {
    threads.emplace_back([&, e] {
      Episode episode(client, absl::StrCat("failover-", e),
                      e % 2 == 0 ? Episode::Transport::kUnary
                                 : Episode::Transport::kStream);
      for (int step = 0; step < kSteps; ++step) {
        absl::StatusOr<v1::ActResponse> response =
            episode.Step(ObservationAt(info, e, step));
        if (!response.ok()) {
          records[e].error = response.status();
          return;
        }
        records[e].steps.push_back(response->step());
        records[e].actions.emplace_back(response->actions().values().begin(),
                                        response->actions().values().end());
        if (++answered == disrupt_at && disrupt && !disrupted.exchange(true)) {
          disruption = std::thread(disrupt);
        }
      }
      records[e].error = episode.Finish();
    });
  }
  for (std::thread& t : threads) t.join();
  if (disruption.joinable()) disruption.join();
  EXPECT_TRUE(disrupt == nullptr || disrupted) << "the run never got that far";
  return records;
}

// Calls of `rpc` `replica` answered OK, from its /metrics.
double Answered(const ServerProcess& replica, const std::string& rpc) {
  const std::string& address = replica.metrics_address();
  const size_t colon = address.rfind(':');
  const testing_util::HttpAnswer metrics = testing_util::HttpRequest(
      std::stoi(address.substr(colon + 1)), "GET", "/metrics");
  EXPECT_EQ(metrics.status, 200) << address;
  if (metrics.status != 200) return 0;
  const std::string series =
      "gcvla_requests_total{rpc=\"" + rpc + "\",code=\"OK\"} ";
  std::istringstream text(metrics.body);
  for (std::string line; std::getline(text, line);) {
    if (line.rfind(series, 0) == 0)
      return std::stod(line.substr(series.size()));
  }
  return 0;
}

std::unique_ptr<PolicyClient> ClientOf(const std::string& address) {
  PolicyClient::Options options;
  options.address = address;
  options.timeout_ms = 30000;  // a 2-core machine running four servers
  absl::StatusOr<std::unique_ptr<PolicyClient>> client =
      PolicyClient::Create(options);
  EXPECT_TRUE(client.ok()) << client.status();
  return client.ok() ? *std::move(client) : nullptr;
}

class FailoverProcessTest : public ::testing::Test {
 protected:
  // One state key for every replica, so each verifies the others' states.
  static std::string KeyFile() {
    static const std::string path = [] {
      const std::string file = ::testing::TempDir() + "failover_state_key";
      std::ofstream(file) << std::string(64, 'a') << "\n";
      chmod(file.c_str(), 0600);
      return file;
    }();
    return path;
  }

  static std::unique_ptr<ServerProcess> StartReplica() {
    auto replica = std::make_unique<ServerProcess>(
        GCVLA_SERVER_BINARY,
        std::vector<std::string>{"--state_key_file", KeyFile(),
                                 "--grace_period_s", "5"});
    std::unique_ptr<PolicyClient> probe = ClientOf(replica->address());
    const absl::Status serving = probe->WaitForServing(absl::Seconds(90));
    EXPECT_TRUE(serving.ok()) << replica->address() << ": " << serving;
    return replica;
  }

  // The same episodes against one replica, once for the suite.
  static void SetUpTestSuite() {
    std::unique_ptr<ServerProcess> alone = StartReplica();
    std::unique_ptr<PolicyClient> client = ClientOf(alone->address());
    absl::StatusOr<v1::ModelInfo> info = client->GetModelInfo();
    ASSERT_TRUE(info.ok()) << info.status();
    info_ = new v1::ModelInfo(*info);
    reference_ = new std::vector<EpisodeRecord>(
        RunEpisodes(client.get(), *info_, 0, nullptr));
  }
  static void TearDownTestSuite() {
    delete info_;
    delete reference_;
  }

  void SetUp() override {
    std::vector<std::string> addresses;
    for (int i = 0; i < kReplicas; ++i) {
      replicas_.push_back(StartReplica());
      addresses.push_back(replicas_.back()->address());
    }
    client_ = ClientOf(absl::StrJoin(addresses, ","));
    ASSERT_NE(client_, nullptr);
    ASSERT_TRUE(client_->target().balanced);
    // Round robin picks among the replicas its channel has connected: ask
    // until every one has answered, so that the episodes' streams spread
    // over all three (else the killed one may hold none, and no call fails
    // over: retries() stayed 0 once under a CPU hog).
    std::vector<double> before;
    for (const auto& replica : replicas_) {
      before.push_back(Answered(*replica, "GetModelInfo"));
    }
    const absl::Time give_up = absl::Now() + absl::Seconds(60);
    for (bool all = false; !all && absl::Now() < give_up;) {
      ASSERT_TRUE(client_->GetModelInfo().ok());
      all = true;
      for (int i = 0; i < kReplicas; ++i) {
        all = all && Answered(*replicas_[i], "GetModelInfo") > before[i];
      }
    }
  }

  // Every episode answered steps 0..kSteps-1 once each, in order, with the
  // reference run's actions.
  void ExpectEveryStepOnceWithTheReferenceActions(
      const std::vector<EpisodeRecord>& records) {
    ASSERT_EQ(reference_->size(), records.size());
    for (int e = 0; e < kEpisodes; ++e) {
      SCOPED_TRACE(absl::StrCat("episode ", e));
      const EpisodeRecord& got = records[e];
      const EpisodeRecord& want = (*reference_)[e];
      ASSERT_TRUE(want.error.ok()) << want.error;
      EXPECT_TRUE(got.error.ok()) << got.error;
      std::vector<int64_t> expected_steps(kSteps);
      for (int s = 0; s < kSteps; ++s) expected_steps[s] = s;
      EXPECT_EQ(got.steps, expected_steps);
      ASSERT_EQ(got.actions.size(), want.actions.size());
      for (size_t s = 0; s < got.actions.size(); ++s) {
        ASSERT_EQ(got.actions[s].size(), want.actions[s].size());
        float worst = 0;
        for (size_t i = 0; i < got.actions[s].size(); ++i) {
          worst =
              std::max(worst, std::abs(got.actions[s][i] - want.actions[s][i]));
        }
        EXPECT_LE(worst, kActionTolerance) << "step " << s;
      }
    }
  }

  static v1::ModelInfo* info_;
  static std::vector<EpisodeRecord>* reference_;
  std::vector<std::unique_ptr<ServerProcess>> replicas_;
  std::unique_ptr<PolicyClient> client_;
};

v1::ModelInfo* FailoverProcessTest::info_ = nullptr;
std::vector<EpisodeRecord>* FailoverProcessTest::reference_ = nullptr;

TEST_F(FailoverProcessTest, KillNineMidRunLosesNoStep) {
  int wait_status = -1;
  const std::vector<EpisodeRecord> records =
      RunEpisodes(client_.get(), *info_, kEpisodes * kSteps / 3,
                  [&] { wait_status = replicas_[1]->SignalAndWait(SIGKILL); });

  ExpectEveryStepOnceWithTheReferenceActions(records);
  EXPECT_TRUE(WIFSIGNALED(wait_status) && WTERMSIG(wait_status) == SIGKILL);
  // The calls in flight on the killed replica, and its streams, failed over.
  EXPECT_GT(client_->retries(), 0);
}

TEST_F(FailoverProcessTest, KillNineBehindNginxLosesNoStep) {
  std::vector<std::string> upstreams;
  for (const auto& replica : replicas_) upstreams.push_back(replica->address());
  testing_util::NginxProcess nginx(
      GCVLA_SOURCE_DIR, ::testing::TempDir() + "failover_nginx", upstreams);
  ASSERT_EQ(nginx.error(), "");
  // One address, the proxy's: nginx spreads the calls. A stream cut off
  // behind it ends INTERNAL "Received RST_STREAM ...", which is retried.
  std::unique_ptr<PolicyClient> proxied = ClientOf(nginx.address());
  ASSERT_FALSE(proxied->target().balanced);
  int wait_status = -1;
  const std::vector<EpisodeRecord> records =
      RunEpisodes(proxied.get(), *info_, kEpisodes * kSteps / 3,
                  [&] { wait_status = replicas_[1]->SignalAndWait(SIGKILL); });

  ExpectEveryStepOnceWithTheReferenceActions(records);
  EXPECT_TRUE(WIFSIGNALED(wait_status) && WTERMSIG(wait_status) == SIGKILL);
  EXPECT_GT(proxied->retries(), 0);
}

TEST_F(FailoverProcessTest, SigtermMidRunIsInvisibleToClients) {
  int wait_status = -1;
  const std::vector<EpisodeRecord> records =
      RunEpisodes(client_.get(), *info_, kEpisodes * kSteps / 3,
                  [&] { wait_status = replicas_[1]->SignalAndWait(SIGTERM); });

  ExpectEveryStepOnceWithTheReferenceActions(records);
  EXPECT_TRUE(WIFEXITED(wait_status) && WEXITSTATUS(wait_status) == 0)
      << "wait status " << wait_status;
}

TEST_F(FailoverProcessTest, IdleStreamOutlivesItsReplicasRollingUpdate) {
  // Three stream episodes, each one step in; then a replica holding at
  // least one of the streams drains and exits while they are idle.
  std::vector<std::unique_ptr<Episode>> episodes;
  for (int e = 0; e < kReplicas; ++e) {
    episodes.push_back(std::make_unique<Episode>(
        client_.get(), absl::StrCat("idle-", e), Episode::Transport::kStream));
    absl::StatusOr<v1::ActResponse> first =
        episodes.back()->Step(ObservationAt(*info_, e, 0));
    ASSERT_TRUE(first.ok()) << first.status();
  }
  int holder = -1;
  for (int r = 0; r < kReplicas && holder < 0; ++r) {
    if (Answered(*replicas_[r], "StreamActions") > 0) holder = r;
  }
  ASSERT_GE(holder, 0) << "no replica answered a stream message";
  const int wait_status = replicas_[holder]->SignalAndWait(SIGTERM);
  ASSERT_TRUE(WIFEXITED(wait_status) && WEXITSTATUS(wait_status) == 0);

  for (int e = 0; e < kReplicas; ++e) {
    absl::StatusOr<v1::ActResponse> next =
        episodes[e]->Step(ObservationAt(*info_, e, 1));
    ASSERT_TRUE(next.ok()) << "episode " << e << ": " << next.status();
    EXPECT_EQ(next->step(), 1);
  }
  // The holder's streams had ended; their steps went to new ones.
  EXPECT_GT(client_->retries(), 0);
}

}  // namespace
}  // namespace gcvla::client
