// Helpers for tests that talk to an in-process PolicyServer over loopback:
// a fake model on the shipped tiny config and a server on it, a synthetic
// RGB8 request at its image size, and a unary Act call with a deadline.
#ifndef GCVLA_TESTS_SERVER_SERVING_TEST_UTIL_H_
#define GCVLA_TESTS_SERVER_SERVING_TEST_UTIL_H_

#include <grpcpp/grpcpp.h>

#include <chrono>
#include <memory>
#include <string>
#include <vector>

#include "gcvla/v1/policy.grpc.pb.h"
#include "models/synthetic_observation.h"
#include "server/policy_server.h"
#include "tests/server/server_test_util.h"
#include "tests/testing/fake_policy_model.h"

namespace gcvla::testing_util {

// A FakePolicyModel serving models/configs/tiny.json as `fingerprint`.
inline std::unique_ptr<FakePolicyModel> MakeFakeModel(
    const std::string& fingerprint = kFingerprint) {
  return std::make_unique<FakePolicyModel>(TinyConfig(), fingerprint);
}

// Starts a PolicyServer with `options` on a fresh fake model (the server
// owns it); `model`, if given, points at that fake model afterwards.
inline std::unique_ptr<PolicyServer> StartFakeServer(
    const PolicyServer::Options& options, FakePolicyModel** model = nullptr) {
  std::unique_ptr<FakePolicyModel> fake = MakeFakeModel();
  if (model != nullptr) *model = fake.get();
  absl::StatusOr<std::unique_ptr<PolicyServer>> server =
      PolicyServer::Start(options, std::move(fake));
  EXPECT_TRUE(server.ok()) << server.status();
  return server.ok() ? *std::move(server) : nullptr;
}

// All three views of synthetic `scene`, RGB8 at the tiny config's image size.
inline v1::ActRequest MakeSyntheticRequest(const std::string& episode_id,
                                           int scene) {
  static const ModelConfig config = TinyConfig();
  v1::ActRequest request;
  request.set_episode_id(episode_id);
  v1::Observation* obs = request.mutable_observation();
  obs->set_instruction("stack the blocks " + std::to_string(scene));
  for (int v = 0; v < kNumViews; ++v) {
    v1::CameraImage* image = obs->add_images();
    image->set_slot(v1::CameraSlot(v + 1));
    image->set_encoding(v1::IMAGE_ENCODING_RGB8);
    image->set_width(config.image_size);
    image->set_height(config.image_size);
    const std::vector<uint8_t> pixels =
        SyntheticImage(config.image_size, config.image_size, scene, v);
    image->set_data(pixels.data(), pixels.size());
  }
  for (int i = 0; i < config.state_dim; ++i) obs->add_state(0.1f * i - 0.2f);
  return request;
}

inline grpc::Status CallAct(v1::PolicyService::Stub& stub,
                            const v1::ActRequest& request,
                            v1::ActResponse* response, int timeout_ms) {
  grpc::ClientContext context;
  context.set_deadline(std::chrono::system_clock::now() +
                       std::chrono::milliseconds(timeout_ms));
  return stub.Act(&context, request, response);
}

}  // namespace gcvla::testing_util

#endif  // GCVLA_TESTS_SERVER_SERVING_TEST_UTIL_H_
