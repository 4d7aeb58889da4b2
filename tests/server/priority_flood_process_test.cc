// Issue 27, HIGH under a NORMAL flood, through the real binary (embedded
// tiny model): one worker, batches of 2, room for 8 NORMAL requests; 24
// NORMAL clients call back to back, so most of them are refused, and while
// they are a HIGH client (a token with the priority role) sends its
// requests one after another. HIGH has room of its own: none of them is
// refused. No timing is asserted; the latency ratio is
// tests/bench/scheduling_bench.py's (docs/BENCHMARKS.md).
#include <grpcpp/grpcpp.h>
#include <gtest/gtest.h>
#include <sys/stat.h>
#include <unistd.h>

#include <atomic>
#include <chrono>
#include <cstdio>
#include <fstream>
#include <map>
#include <mutex>
#include <string>
#include <thread>
#include <vector>

#include "absl/synchronization/notification.h"
#include "absl/time/time.h"
#include "gcvla/v1/policy.grpc.pb.h"
#include "tests/testing/real_server_calls.h"
#include "tests/testing/server_process.h"

namespace gcvla {
namespace {

constexpr int kFloodClients = 24;
constexpr int kHighRequests = 20;
// Hang guards only: every wait below is on an event.
constexpr auto kCallDeadline = std::chrono::seconds(60);
constexpr absl::Duration kFirstRefusalGuard = absl::Seconds(120);

const std::string kFloodToken(40, 'n');
const std::string kRobotToken(40, 'h');

std::string WriteTokenFile() {
  const std::string path = ::testing::TempDir() + "priority_flood_tokens_" +
                           std::to_string(getpid());
  std::ofstream(path) << kFloodToken << " client\n"
                      << kRobotToken << " client,priority\n";
  chmod(path.c_str(), 0600);
  return path;
}

grpc::Status Act(v1::PolicyService::Stub& stub, const std::string& token,
                 v1::ActRequest request, v1::Priority priority) {
  grpc::ClientContext context;
  context.AddMetadata("authorization", "Bearer " + token);
  context.set_deadline(std::chrono::system_clock::now() + kCallDeadline);
  request.set_priority(priority);
  v1::ActResponse response;
  return stub.Act(&context, request, &response);
}

// The NORMAL clients: each calls until stopped, counting answers by code.
class NormalFlood {
 public:
  NormalFlood(v1::PolicyService::Stub* stub, const v1::ActRequest& request) {
    for (int c = 0; c < kFloodClients; ++c) {
      threads_.emplace_back([this, stub, request, c] {
        v1::ActRequest mine = request;
        mine.set_episode_id("flood-" + std::to_string(c));
        while (!stop_.load()) {
          Count(Act(*stub, kFloodToken, mine, v1::PRIORITY_NORMAL));
        }
      });
    }
  }
  ~NormalFlood() { Stop(); }

  void Stop() {
    stop_ = true;
    for (std::thread& t : threads_) {
      if (t.joinable()) t.join();
    }
  }
  bool AwaitFirstRefusal() {
    return first_refusal_.WaitForNotificationWithTimeout(kFirstRefusalGuard);
  }
  int refused() const { return refused_.load(); }
  int answered() const { return answered_.load(); }
  std::map<grpc::StatusCode, int> others() {
    std::lock_guard<std::mutex> lock(mu_);
    return others_;
  }

 private:
  void Count(const grpc::Status& status) {
    if (status.ok()) {
      ++answered_;
    } else if (status.error_code() == grpc::StatusCode::RESOURCE_EXHAUSTED) {
      ++refused_;
      std::call_once(once_, [this] { first_refusal_.Notify(); });
    } else {
      std::lock_guard<std::mutex> lock(mu_);
      ++others_[status.error_code()];
    }
  }

  std::atomic<bool> stop_{false};
  std::atomic<int> refused_{0};
  std::atomic<int> answered_{0};
  std::once_flag once_;
  absl::Notification first_refusal_;
  std::mutex mu_;
  std::map<grpc::StatusCode, int> others_;
  std::vector<std::thread> threads_;
};

TEST(PriorityFloodProcessTest, HighIsNeverRefusedWhileNormalIs) {
  const std::string token_file = WriteTokenFile();
  testing_util::ServerProcess server(
      GCVLA_SERVER_BINARY,
      {"--auth_token_file=" + token_file, "--num_workers=1",
       "--max_batch_size=2", "--max_queue_size=8", "--high_max_queue_size=8",
       "--intra_op_threads=1"});
  ASSERT_TRUE(server.started());
  ASSERT_FALSE(server.address().empty()) << "the server never served";
  auto flood_stub = v1::PolicyService::NewStub(grpc::CreateChannel(
      server.address(), grpc::InsecureChannelCredentials()));
  auto robot_stub = v1::PolicyService::NewStub(grpc::CreateChannel(
      server.address(), grpc::InsecureChannelCredentials()));
  v1::ModelInfo info;
  {
    grpc::ClientContext context;
    context.AddMetadata("authorization", "Bearer " + kRobotToken);
    ASSERT_TRUE(robot_stub->GetModelInfo(&context, {}, &info).ok());
  }
  NormalFlood flood(flood_stub.get(),
                    testing_util::MinimalActRequest(info, "flood"));
  ASSERT_TRUE(flood.AwaitFirstRefusal()) << "NORMAL was never refused";

  const int refused_before = flood.refused();
  std::map<grpc::StatusCode, int> high_codes;
  const v1::ActRequest robot = testing_util::MinimalActRequest(info, "robot");
  for (int i = 0; i < kHighRequests; ++i) {
    ++high_codes[Act(*robot_stub, kRobotToken, robot, v1::PRIORITY_HIGH)
                     .error_code()];
  }
  const int refused_during_high = flood.refused() - refused_before;
  flood.Stop();
  std::remove(token_file.c_str());

  EXPECT_EQ(high_codes.count(grpc::StatusCode::RESOURCE_EXHAUSTED), 0u)
      << high_codes[grpc::StatusCode::RESOURCE_EXHAUSTED]
      << " HIGH requests refused";
  const std::map<grpc::StatusCode, int> all_ok = {
      {grpc::StatusCode::OK, kHighRequests}};
  EXPECT_EQ(high_codes, all_ok) << "code -> HIGH requests";
  // The flood was refused while the HIGH requests ran, and also served.
  EXPECT_GT(refused_during_high, 0);
  EXPECT_GT(flood.answered(), 0);
  EXPECT_TRUE(flood.others().empty())
      << "NORMAL failed with code " << flood.others().begin()->first;
}

}  // namespace
}  // namespace gcvla
