// The gcvla_server binary as a process and SIGTERM: while a request is in
// flight it answers that request, then exits 0; during warm-up it exits 0
// without ever reporting SERVING; under load from 8 clients every request
// the server accepted reaches its client (counted on both sides).
#include "tests/testing/server_process.h"

#include <grpcpp/grpcpp.h>
#include <gtest/gtest.h>
#include <signal.h>
#include <sys/wait.h>

#include <regex>
#include <thread>
#include <vector>

#include "gcvla/v1/policy.grpc.pb.h"
#include "server/read_file.h"
#include "tests/testing/clients_until_refused.h"
#include "tests/testing/raw_http.h"
#include "tests/testing/real_server_calls.h"

namespace gcvla {
namespace {

// The log so far; empty until the server has created it.
std::string ReadText(const std::string& path) {
  return ReadFileToString(path).value_or("");
}

// Waits (up to ~60 s) until the file at `path` contains `text`.
bool AwaitLogLine(const std::string& path, const std::string& text) {
  for (int i = 0; i < 12000; ++i) {
    if (ReadText(path).find(text) != std::string::npos) return true;
    std::this_thread::sleep_for(std::chrono::milliseconds(5));
  }
  return false;
}

// How long a test waits on a condition before it calls it a hang.
constexpr auto kHangGuard = std::chrono::seconds(60);

// Polls `condition` until it holds or kHangGuard passes; its last value.
template <typename Condition>
bool AwaitCondition(Condition condition) {
  const auto give_up = std::chrono::steady_clock::now() + kHangGuard;
  while (!condition() && std::chrono::steady_clock::now() < give_up) {
    std::this_thread::sleep_for(std::chrono::milliseconds(5));
  }
  return condition();
}

// The server's /metrics text, empty when it does not answer.
std::string MetricsText(const testing_util::ServerProcess& server) {
  const std::string& address = server.metrics_address();
  const int port = std::stoi(address.substr(address.rfind(':') + 1));
  return testing_util::HttpRequest(port, "GET", "/metrics").body;
}

// What a client whose call the server never accepted sees once it shuts
// down: UNAVAILABLE, or the bare CANCELLED of a call it dropped before
// running it (grpc/grpc#41785; the client retries both, see
// tests/golden/retry_classification.json).
bool RefusedAtShutdown(const grpc::Status& status) {
  return status.error_code() == grpc::StatusCode::UNAVAILABLE ||
         (status.error_code() == grpc::StatusCode::CANCELLED &&
          status.error_message() == "CANCELLED");
}

std::string StderrPath(const std::string& test) {
  return ::testing::TempDir() + "/" + test + "." + std::to_string(getpid()) +
         ".stderr";
}

TEST(ServerProcessTest, SigtermAnswersInFlightRequestAndExitsZero) {
  testing_util::ServerProcess server(
      GCVLA_SERVER_BINARY,
      {"--batching=fixed_delay", "--max_queue_delay_us=1000000",
       "--max_batch_size=8"});
  ASSERT_TRUE(server.started());
  const std::string& address = server.address();
  auto stub = v1::PolicyService::NewStub(
      grpc::CreateChannel(address, grpc::InsecureChannelCredentials()));
  v1::ModelInfo info;
  const grpc::Status info_status = testing_util::AwaitModelInfo(*stub, &info);
  ASSERT_TRUE(info_status.ok()) << info_status.error_message();

  const v1::ActRequest request =
      testing_util::MinimalActRequest(info, "sigterm");
  grpc::Status act_status;
  v1::ActResponse response;
  std::thread in_flight([&] {
    grpc::ClientContext context;
    context.set_deadline(std::chrono::system_clock::now() +
                         std::chrono::seconds(20));
    act_status = stub->Act(&context, request, &response);
  });
  // The request waits up to 1 s for its batch; signal while it waits,
  // once the server counts it in flight.
  const bool accepted = AwaitCondition([&] {
    return MetricsText(server).find("\ngcvla_in_flight_requests 1\n") !=
           std::string::npos;
  });
  const int wait_status = server.SignalAndWait(SIGTERM);
  in_flight.join();
  EXPECT_TRUE(accepted) << "the request was never in flight";
  EXPECT_TRUE(act_status.ok()) << act_status.error_message();
  EXPECT_EQ(response.actions().values_size(), 10 * 32);
  ASSERT_NE(wait_status, -1);
  ASSERT_TRUE(WIFEXITED(wait_status));
  EXPECT_EQ(WEXITSTATUS(wait_status), 0);
}

// Warm-up runs a full batch of 64 (about a second on the tiny model); the
// signal, sent within milliseconds of the "warming up" line, lands in it.
// The process exits 0 once the batch returns, never SERVING.
TEST(ServerProcessTest, SigtermDuringWarmupExitsZeroWithoutServing) {
  const std::string log = StderrPath("warmup");
  testing_util::ServerProcess server(GCVLA_SERVER_BINARY,
                                     {"--max_batch_size=64"}, log);
  ASSERT_TRUE(server.started());
  ASSERT_TRUE(AwaitLogLine(log, "warming up")) << ReadText(log);
  const int wait_status = server.SignalAndWait(SIGTERM);
  ASSERT_NE(wait_status, -1);
  ASSERT_TRUE(WIFEXITED(wait_status)) << ReadText(log);
  EXPECT_EQ(WEXITSTATUS(wait_status), 0);
  const std::string text = ReadText(log);
  EXPECT_NE(text.find("signal 15 during"), std::string::npos) << text;
  EXPECT_EQ(text.find("SERVING\n"), std::string::npos) << text;
}

TEST(ServerProcessTest, SigtermUnderLoadLosesNoAcceptedRequest) {
  const std::string log = StderrPath("load");
  testing_util::ServerProcess server(
      GCVLA_SERVER_BINARY, {"--max_batch_size=8", "--grace_period_s=20"}, log);
  ASSERT_TRUE(server.started());
  auto stub = v1::PolicyService::NewStub(grpc::CreateChannel(
      server.address(), grpc::InsecureChannelCredentials()));
  v1::ModelInfo info;
  const grpc::Status info_status = testing_util::AwaitModelInfo(*stub, &info);
  ASSERT_TRUE(info_status.ok()) << info_status.error_message();
  ASSERT_TRUE(AwaitLogLine(log, "SERVING")) << ReadText(log);

  constexpr int kClients = 8;
  std::vector<v1::ActRequest> requests;
  for (int c = 0; c < kClients; ++c) {
    requests.push_back(
        testing_util::MinimalActRequest(info, "load-" + std::to_string(c)));
  }
  testing_util::ClientsUntilRefused clients(kClients, [&](int c, int) {
    grpc::ClientContext context;
    context.set_deadline(std::chrono::system_clock::now() +
                         std::chrono::seconds(30));
    v1::ActResponse response;
    return stub->Act(&context, requests[c], &response);
  });
  // Under load: the clients have had answers before the signal.
  const bool loaded =
      AwaitCondition([&] { return clients.answered() >= 4 * kClients; });
  const int wait_status = server.SignalAndWait(SIGTERM);
  clients.Join();
  EXPECT_TRUE(loaded) << clients.answered() << " answered before SIGTERM";
  ASSERT_NE(wait_status, -1);
  ASSERT_TRUE(WIFEXITED(wait_status)) << ReadText(log);
  EXPECT_EQ(WEXITSTATUS(wait_status), 0);

  for (int c = 0; c < clients.size(); ++c) {
    EXPECT_TRUE(RefusedAtShutdown(clients.last(c)))
        << c << ": " << clients.last(c).error_code() << " "
        << clients.last(c).error_message();
  }
  const int answered = clients.answered();
  const std::string text = ReadText(log);
  std::smatch m;
  ASSERT_TRUE(std::regex_search(
      text, m,
      std::regex(R"(stopped: (\d+) requests accepted, (\d+) run, (\d+) )"
                 R"(rejected in the queue, (-?\d+) unaccounted)")))
      << text;
  EXPECT_GT(answered, 0);
  EXPECT_EQ(std::stoi(m[2].str()), answered) << "run on the server vs OK";
  EXPECT_EQ(std::stoi(m[1].str()), answered) << text;
  EXPECT_EQ(m[3].str(), "0");
  EXPECT_EQ(m[4].str(), "0");
}

}  // namespace
}  // namespace gcvla
