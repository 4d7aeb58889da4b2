// The gcvla_server binary as a process: SIGTERM while a request is in flight
// answers that request, then exits 0.
#include "tests/testing/server_process.h"

#include <grpcpp/grpcpp.h>
#include <gtest/gtest.h>
#include <signal.h>
#include <sys/wait.h>

#include <thread>

#include "gcvla/v1/policy.grpc.pb.h"
#include "tests/testing/real_server_calls.h"
#include "tests/testing/real_server_calls.h"

namespace gcvla {
namespace {

TEST(ServerProcessTest, SigtermAnswersInFlightRequestAndExitsZero) {
  testing_util::ServerProcess server(
      GCVLA_SERVER_BINARY,
      {"--max_queue_delay_us=1000000", "--max_batch_size=8"});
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
  // The request waits up to 1 s for its batch; signal while it waits.
  std::this_thread::sleep_for(std::chrono::milliseconds(300));
  const int wait_status = server.SignalAndWait(SIGTERM);
  in_flight.join();
  EXPECT_TRUE(act_status.ok()) << act_status.error_message();
  EXPECT_EQ(response.actions().values_size(), 10 * 32);
  ASSERT_NE(wait_status, -1);
  ASSERT_TRUE(WIFEXITED(wait_status));
  EXPECT_EQ(WEXITSTATUS(wait_status), 0);
}

}  // namespace
}  // namespace gcvla
