// The gcvla_server binary against the inputs of a hostile-input run: each
// is refused with a status naming the field or rule, and the server's
// memory stays bounded.
#include <grpcpp/grpcpp.h>
#include <gtest/gtest.h>

#include <chrono>
#include <fstream>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <string>
#include <thread>
#include <vector>

#include "gcvla/v1/policy.grpc.pb.h"
#include "gmock/gmock.h"
#include "tests/testing/real_server_calls.h"
#include "tests/testing/server_process.h"

namespace gcvla {
namespace {

using ::testing::HasSubstr;

// VmRSS of `pid` in KiB, or -1.
int64_t RssKib(pid_t pid) {
  std::ifstream status("/proc/" + std::to_string(pid) + "/status");
  std::string line;
  while (std::getline(status, line)) {
    if (line.rfind("VmRSS:", 0) == 0) return std::stoll(line.substr(6));
  }
  return -1;
}

class HostileInputTest : public ::testing::Test {
 protected:
  void SetUp() override {
    ASSERT_TRUE(server_.started());
    stub_ = v1::PolicyService::NewStub(grpc::CreateChannel(
        server_.address(), grpc::InsecureChannelCredentials()));
    const grpc::Status status = testing_util::AwaitModelInfo(*stub_, &info_);
    ASSERT_TRUE(status.ok()) << status.error_message();
  }

  v1::ActRequest GoodRequest() const {
    return testing_util::MinimalActRequest(info_, "hostile");
  }

  grpc::Status Act(const v1::ActRequest& request, v1::ActResponse* response) {
    grpc::ClientContext context;
    context.set_deadline(std::chrono::system_clock::now() +
                         std::chrono::seconds(30));
    return stub_->Act(&context, request, response);
  }

  testing_util::ServerProcess server_{GCVLA_SERVER_BINARY, {}};
  std::unique_ptr<v1::PolicyService::Stub> stub_;
  v1::ModelInfo info_;
};

TEST_F(HostileInputTest, HugeStateIsRefusedNamingTheIndexNeverNanActions) {
  v1::ActRequest request = GoodRequest();
  for (int i = 0; i < request.observation().state_size(); ++i) {
    request.mutable_observation()->set_state(i, i % 2 == 0 ? 3e38f : -3e38f);
  }
  v1::ActResponse response;
  const grpc::Status status = Act(request, &response);
  EXPECT_EQ(status.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  EXPECT_THAT(status.error_message(),
              HasSubstr("observation.state[0]: is 3e+38, 3e+38 standard "
                        "deviations from the package's state_mean"));
  EXPECT_EQ(response.actions().values_size(), 0);
  // The same request with a sane state is answered, all finite.
  ASSERT_TRUE(Act(GoodRequest(), &response).ok());
  for (float v : response.actions().values()) EXPECT_TRUE(std::isfinite(v));
}

TEST_F(HostileInputTest, PngBombsAreRefusedFromTheirHeadersWithBoundedRss) {
  // Three black 4096x4096 PNGs per request (about 50 KB each), 8 at once.
  std::vector<uchar> png;
  ASSERT_TRUE(cv::imencode(".png", cv::Mat::zeros(4096, 4096, CV_8UC3), png));
  ASSERT_LT(png.size(), 200000u);
  v1::ActRequest bomb = GoodRequest();
  bomb.mutable_observation()->clear_images();
  for (v1::CameraSlot slot : {v1::CAMERA_SLOT_HEAD, v1::CAMERA_SLOT_WRIST_LEFT,
                              v1::CAMERA_SLOT_WRIST_RIGHT}) {
    v1::CameraImage* image = bomb.mutable_observation()->add_images();
    image->set_slot(slot);
    image->set_encoding(v1::IMAGE_ENCODING_PNG);
    image->set_data(png.data(), png.size());
  }
  v1::ActResponse warm;
  ASSERT_TRUE(Act(GoodRequest(), &warm).ok());
  const int64_t rss_before = RssKib(server_.pid());
  ASSERT_GT(rss_before, 0);
  std::vector<grpc::Status> statuses(8);
  std::vector<std::thread> calls;
  for (int round = 0; round < 3; ++round) {
    for (int i = 0; i < 8; ++i) {
      calls.emplace_back([&, i] {
        v1::ActResponse response;
        statuses[i] = Act(bomb, &response);
      });
    }
    for (std::thread& t : calls) t.join();
    calls.clear();
    for (const grpc::Status& status : statuses) {
      EXPECT_EQ(status.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
      EXPECT_THAT(status.error_message(),
                  HasSubstr("observation.images: decoding them takes "
                            "50331648 pixels, more than the per-request "
                            "budget"));
    }
  }
  // Decoding any one of them would take 48 MiB of RGB; none was decoded.
  const int64_t rss_after = RssKib(server_.pid());
  EXPECT_LT(rss_after - rss_before, 32 * 1024)
      << "RSS grew from " << rss_before << " to " << rss_after << " KiB";
}

}  // namespace
}  // namespace gcvla
