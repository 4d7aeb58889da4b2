// The gcvla_server binary as a process: SIGTERM while a request is in flight
// answers that request, then exits 0.
#include <arpa/inet.h>
#include <grpcpp/grpcpp.h>
#include <gtest/gtest.h>
#include <netinet/in.h>
#include <signal.h>
#include <sys/socket.h>
#include <sys/wait.h>
#include <unistd.h>

#include <thread>

#include "gcvla/v1/policy.grpc.pb.h"

namespace gcvla {
namespace {

// A free loopback port: bind to 0, read it back, release it.
int FreePort() {
  const int fd = socket(AF_INET, SOCK_STREAM, 0);
  sockaddr_in addr = {};
  addr.sin_family = AF_INET;
  addr.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  addr.sin_port = 0;
  bind(fd, reinterpret_cast<sockaddr*>(&addr), sizeof(addr));
  socklen_t len = sizeof(addr);
  getsockname(fd, reinterpret_cast<sockaddr*>(&addr), &len);
  close(fd);
  return ntohs(addr.sin_port);
}

TEST(ServerProcessTest, SigtermAnswersInFlightRequestAndExitsZero) {
  const std::string address = "127.0.0.1:" + std::to_string(FreePort());
  // Not the default side port: tests run in parallel.
  const std::string metrics_flag =
      "--metrics_address=127.0.0.1:" + std::to_string(FreePort());
  const pid_t pid = fork();
  ASSERT_GE(pid, 0);
  if (pid == 0) {
    execl(GCVLA_SERVER_BINARY, GCVLA_SERVER_BINARY, "--listen", address.c_str(),
          "--max_queue_delay_us=1000000", "--max_batch_size=8",
          metrics_flag.c_str(), static_cast<char*>(nullptr));
    _exit(127);
  }
  // Never leave the child behind, whatever assertion fails below.
  struct KillOnExit {
    pid_t pid;
    bool reaped = false;
    ~KillOnExit() {
      if (!reaped && pid > 0 && kill(pid, SIGKILL) == 0) {
        waitpid(pid, nullptr, 0);
      }
    }
  } guard{pid};
  auto stub = v1::PolicyService::NewStub(
      grpc::CreateChannel(address, grpc::InsecureChannelCredentials()));
  v1::ModelInfo info;
  grpc::Status info_status;
  for (int i = 0; i < 300; ++i) {  // up to ~30 s for start-up
    grpc::ClientContext context;
    context.set_deadline(std::chrono::system_clock::now() +
                         std::chrono::milliseconds(100));
    info_status = stub->GetModelInfo(&context, {}, &info);
    if (info_status.ok()) break;
    std::this_thread::sleep_for(std::chrono::milliseconds(100));
  }
  ASSERT_TRUE(info_status.ok()) << info_status.error_message();

  v1::ActRequest request;
  request.set_episode_id("sigterm");
  v1::CameraImage* image = request.mutable_observation()->add_images();
  image->set_slot(v1::CAMERA_SLOT_HEAD);
  image->set_encoding(v1::IMAGE_ENCODING_RGB8);
  image->set_width(info.image_size());
  image->set_height(info.image_size());
  image->set_data(std::string(info.image_size() * info.image_size() * 3, 'x'));
  for (uint32_t i = 0; i < info.state_dim(); ++i) {
    request.mutable_observation()->add_state(0.f);
  }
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
  ASSERT_EQ(kill(pid, SIGTERM), 0);
  in_flight.join();
  int wait_status = 0;
  ASSERT_EQ(waitpid(pid, &wait_status, 0), pid);
  guard.reaped = true;
  EXPECT_TRUE(act_status.ok()) << act_status.error_message();
  EXPECT_EQ(response.actions().values_size(), 10 * 32);
  ASSERT_TRUE(WIFEXITED(wait_status));
  EXPECT_EQ(WEXITSTATUS(wait_status), 0);
}

}  // namespace
}  // namespace gcvla
