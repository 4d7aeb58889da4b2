// Calls the real-binary tests (tests/testing/server_process.h) share: wait
// for a starting gcvla_server to answer GetModelInfo, and the smallest valid
// ActRequest for the model it serves (one RGB8 head view, zero state).
#ifndef GCVLA_TESTS_TESTING_REAL_SERVER_CALLS_H_
#define GCVLA_TESTS_TESTING_REAL_SERVER_CALLS_H_

#include <grpcpp/grpcpp.h>

#include <chrono>
#include <string>
#include <thread>

#include "gcvla/v1/policy.grpc.pb.h"

namespace gcvla::testing_util {

// Asks every 100 ms for up to ~30 s (model load and warm-up); the last
// status, OK with `info` filled once the server answers.
inline grpc::Status AwaitModelInfo(v1::PolicyService::Stub& stub,
                                   v1::ModelInfo* info) {
  grpc::Status status;
  for (int i = 0; i < 300; ++i) {
    grpc::ClientContext context;
    context.set_deadline(std::chrono::system_clock::now() +
                         std::chrono::milliseconds(100));
    status = stub.GetModelInfo(&context, {}, info);
    if (status.ok()) break;
    std::this_thread::sleep_for(std::chrono::milliseconds(100));
  }
  return status;
}

inline v1::ActRequest MinimalActRequest(const v1::ModelInfo& info,
                                        const std::string& episode_id) {
  v1::ActRequest request;
  request.set_episode_id(episode_id);
  v1::CameraImage* image = request.mutable_observation()->add_images();
  image->set_slot(v1::CAMERA_SLOT_HEAD);
  image->set_encoding(v1::IMAGE_ENCODING_RGB8);
  image->set_width(info.image_size());
  image->set_height(info.image_size());
  image->set_data(std::string(info.image_size() * info.image_size() * 3, 'x'));
  for (uint32_t i = 0; i < info.state_dim(); ++i) {
    request.mutable_observation()->add_state(0.f);
  }
  return request;
}

}  // namespace gcvla::testing_util

#endif  // GCVLA_TESTS_TESTING_REAL_SERVER_CALLS_H_
