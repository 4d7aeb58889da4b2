// The served PolicyService over real gRPC on loopback: cross-episode
// batching, stream vs unary equality, stateless episodes across servers,
// validation through the wire, deadlines, overload and drain.
#include "server/policy_server.h"

#include <gmock/gmock.h>
#include <grpcpp/grpcpp.h>
#include <gtest/gtest.h>

#include <thread>

#include "gcvla/v1/policy.grpc.pb.h"
#include "models/synthetic_observation.h"
#include "server/default_model.h"
#include "tests/server/serving_test_util.h"

namespace gcvla {
namespace {

using ::testing::ElementsAreArray;
using ::testing::HasSubstr;

std::unique_ptr<PolicyServer> StartServer(int max_batch_size,
                                          int64_t max_queue_delay_us,
                                          int max_queue_size = 256) {
  PolicyServer::Options options;
  options.listen_address = "127.0.0.1:0";
  options.batching.max_batch_size = max_batch_size;
  options.batching.max_queue_delay_us = max_queue_delay_us;
  options.batching.max_queue_size = max_queue_size;
  auto model = LoadDefaultModel({});
  EXPECT_TRUE(model.ok()) << model.status();
  auto server = PolicyServer::Start(options, *std::move(model));
  EXPECT_TRUE(server.ok()) << server.status();
  return *std::move(server);
}

std::unique_ptr<v1::PolicyService::Stub> Connect(const PolicyServer& server) {
  return v1::PolicyService::NewStub(
      grpc::CreateChannel("127.0.0.1:" + std::to_string(server.port()),
                          grpc::InsecureChannelCredentials()));
}

// A synthetic observation for `scene`, as RGB8 at the model's image size.
v1::ActRequest MakeRequest(const std::string& episode_id, int scene) {
  return testing_util::MakeSyntheticRequest(episode_id, scene);
}

grpc::Status Call(v1::PolicyService::Stub& stub, const v1::ActRequest& request,
                  v1::ActResponse* response, int timeout_ms = 20000) {
  return testing_util::CallAct(stub, request, response, timeout_ms);
}

float MaxAbsDiff(const v1::ActResponse& a, const v1::ActResponse& b) {
  EXPECT_EQ(a.actions().values_size(), b.actions().values_size());
  float diff = 0.f;
  for (int i = 0; i < a.actions().values_size(); ++i) {
    diff =
        std::max(diff, std::abs(a.actions().values(i) - b.actions().values(i)));
  }
  return diff;
}

TEST(PolicyServerTest, SixteenConcurrentEpisodesBatchAndMatchSoloRuns) {
  auto server =
      StartServer(/*max_batch_size=*/16, /*max_queue_delay_us=*/50000);
  auto stub = Connect(*server);
  std::vector<v1::ActResponse> batched(16);
  std::vector<grpc::Status> statuses(16);
  std::vector<std::thread> episodes;
  for (int i = 0; i < 16; ++i) {
    episodes.emplace_back([&, i] {
      v1::ActRequest request = MakeRequest("episode-" + std::to_string(i), i);
      request.mutable_options()->set_gcrf_mode(v1::GcrfMode(1 + i % 3));
      request.mutable_options()->set_placement(
          v1::ResidualPlacement(1 + i % 3));
      statuses[i] = Call(*stub, request, &batched[i]);
    });
  }
  for (auto& t : episodes) t.join();
  uint32_t largest_batch = 0;
  for (int i = 0; i < 16; ++i) {
    ASSERT_TRUE(statuses[i].ok()) << statuses[i].error_message();
    largest_batch = std::max(largest_batch, batched[i].timing().batch_size());
  }
  EXPECT_GT(largest_batch, 1u);

  auto solo_server =
      StartServer(/*max_batch_size=*/1, /*max_queue_delay_us=*/0);
  auto solo_stub = Connect(*solo_server);
  for (int i = 0; i < 16; ++i) {
    v1::ActRequest request = MakeRequest("episode-" + std::to_string(i), i);
    request.mutable_options()->set_gcrf_mode(v1::GcrfMode(1 + i % 3));
    request.mutable_options()->set_placement(v1::ResidualPlacement(1 + i % 3));
    v1::ActResponse alone;
    ASSERT_TRUE(Call(*solo_stub, request, &alone).ok());
    EXPECT_EQ(alone.timing().batch_size(), 1u);
    EXPECT_LE(MaxAbsDiff(batched[i], alone), 1e-4f) << i;
    EXPECT_EQ(batched[i].seed(), alone.seed());
    EXPECT_EQ(batched[i].gcrf().intervened(), alone.gcrf().intervened());
  }
}

TEST(PolicyServerTest, StreamEpisodeEqualsUnaryEpisode) {
  auto server = StartServer(8, 1000);
  auto stub = Connect(*server);
  constexpr int kSteps = 20;
  std::vector<v1::ActResponse> unary(kSteps), streamed(kSteps);
  v1::EpisodeState state;
  for (int step = 0; step < kSteps; ++step) {
    v1::ActRequest request = MakeRequest("ep-stream", step);
    *request.mutable_state() = state;
    ASSERT_TRUE(Call(*stub, request, &unary[step]).ok());
    state = unary[step].next_state();
  }
  grpc::ClientContext context;
  auto stream = stub->StreamActions(&context);
  state.Clear();
  for (int step = 0; step < kSteps; ++step) {
    v1::ActRequest request = MakeRequest("ep-stream", step);
    *request.mutable_state() = state;
    ASSERT_TRUE(stream->Write(request));
    ASSERT_TRUE(stream->Read(&streamed[step]));
    state = streamed[step].next_state();
  }
  stream->WritesDone();
  ASSERT_TRUE(stream->Finish().ok());
  for (int step = 0; step < kSteps; ++step) {
    EXPECT_EQ(streamed[step].step(), step);
    EXPECT_EQ(streamed[step].seed(), unary[step].seed());
    // Each step runs alone in its batch on both paths: the same computation,
    // so the same bits (docs/TESTING.md).
    EXPECT_THAT(streamed[step].actions().values(),
                ElementsAreArray(unary[step].actions().values()))
        << step;
    EXPECT_EQ(streamed[step].next_state().blob(),
              unary[step].next_state().blob())
        << step;
  }
}

TEST(PolicyServerTest, StreamRefusesASecondEpisode) {
  auto server = StartServer(4, 0);
  auto stub = Connect(*server);
  grpc::ClientContext context;
  auto stream = stub->StreamActions(&context);
  v1::ActResponse response;
  ASSERT_TRUE(stream->Write(MakeRequest("first", 0)));
  ASSERT_TRUE(stream->Read(&response));
  ASSERT_TRUE(stream->Write(MakeRequest("second", 0)));
  EXPECT_FALSE(stream->Read(&response));
  const grpc::Status status = stream->Finish();
  EXPECT_EQ(status.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  EXPECT_THAT(status.error_message(), HasSubstr("episode_id"));
}

TEST(PolicyServerTest, EpisodeStateFromOneServerContinuesOnAnother) {
  auto server_a = StartServer(4, 0);
  auto stub_a = Connect(*server_a);
  std::vector<v1::ActResponse> on_a(4);
  v1::EpisodeState state;
  for (int step = 0; step < 4; ++step) {
    v1::ActRequest request = MakeRequest("ep-move", step);
    *request.mutable_state() = state;
    ASSERT_TRUE(Call(*stub_a, request, &on_a[step]).ok());
    state = on_a[step].next_state();
  }
  server_a.reset();  // A is gone; B is a fresh process-equivalent

  auto server_b = StartServer(4, 0);
  auto stub_b = Connect(*server_b);
  v1::ActRequest request = MakeRequest("ep-move", 3);
  *request.mutable_state() = on_a[2].next_state();
  v1::ActResponse on_b;
  ASSERT_TRUE(Call(*stub_b, request, &on_b).ok());
  EXPECT_EQ(on_b.step(), 3);
  EXPECT_EQ(on_b.model_fingerprint(), on_a[3].model_fingerprint());
  // Same binary, host and batch shape (one request): the same bits.
  EXPECT_THAT(on_b.actions().values(),
              ElementsAreArray(on_a[3].actions().values()));
  EXPECT_EQ(on_b.next_state().blob(), on_a[3].next_state().blob());
}

TEST(PolicyServerTest, InvalidRequestFailsAloneWithoutPoisoningItsBatch) {
  auto server = StartServer(8, 50000);
  auto stub = Connect(*server);
  v1::ActRequest bad = MakeRequest("bad", 0);
  bad.mutable_observation()->mutable_images(1)->set_data("short");
  v1::ActRequest good = MakeRequest("good", 1);
  grpc::Status bad_status, good_status;
  v1::ActResponse bad_response, good_response;
  std::thread t([&] { bad_status = Call(*stub, bad, &bad_response); });
  good_status = Call(*stub, good, &good_response);
  t.join();
  EXPECT_EQ(bad_status.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  EXPECT_THAT(bad_status.error_message(), HasSubstr("observation.images[1]"));
  ASSERT_TRUE(good_status.ok()) << good_status.error_message();
  EXPECT_EQ(good_response.actions().values_size(), 10 * 32);
}

TEST(PolicyServerTest, ForeignEpisodeStateIsFailedPrecondition) {
  auto server = StartServer(4, 0);
  auto stub = Connect(*server);
  v1::ActResponse first;
  ASSERT_TRUE(Call(*stub, MakeRequest("ep", 0), &first).ok());
  std::string blob = first.next_state().blob();
  blob[10] ^= 0x01;  // inside the fingerprint: the checksum no longer holds
  v1::ActRequest request = MakeRequest("ep", 1);
  request.mutable_state()->set_blob(blob);
  v1::ActResponse response;
  const grpc::Status status = Call(*stub, request, &response);
  EXPECT_EQ(status.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  EXPECT_THAT(status.error_message(), HasSubstr("state.blob"));
}

TEST(PolicyServerTest, ShortDeadlineExpiresInQueueAndNeverRuns) {
  // The batch waits 2 s to fill; the request's 100 ms deadline passes first.
  auto server =
      StartServer(/*max_batch_size=*/8, /*max_queue_delay_us=*/2000000);
  auto stub = Connect(*server);
  v1::ActResponse response;
  const grpc::Status status =
      Call(*stub, MakeRequest("late", 0), &response, /*timeout_ms=*/100);
  EXPECT_EQ(status.error_code(), grpc::StatusCode::DEADLINE_EXCEEDED);
  server->Drain(absl::Seconds(5));  // closes the batch: the task is rejected
  EXPECT_EQ(server->runner().rows_computed(), 0);
}

TEST(PolicyServerTest, FullQueueAnswersResourceExhaustedAtOnce) {
  auto server = StartServer(/*max_batch_size=*/8, /*max_queue_delay_us=*/500000,
                            /*max_queue_size=*/1);
  auto stub = Connect(*server);
  v1::ActResponse queued_response;
  grpc::Status queued_status;
  std::thread queued([&] {
    queued_status = Call(*stub, MakeRequest("first", 0), &queued_response);
  });
  // Wait until the first request sits in the queue, alone.
  for (int i = 0; i < 5000 && server->queue_depth() == 0; ++i) {
    std::this_thread::sleep_for(std::chrono::milliseconds(1));
  }
  ASSERT_EQ(server->queue_depth(), 1u);
  v1::ActResponse response;
  const grpc::Status status = Call(*stub, MakeRequest("second", 1), &response);
  EXPECT_EQ(status.error_code(), grpc::StatusCode::RESOURCE_EXHAUSTED);
  EXPECT_THAT(status.error_message(), HasSubstr("queue"));
  // Refused at once: the first request's batch has not even run yet.
  EXPECT_EQ(server->runner().rows_computed(), 0);
  queued.join();
  EXPECT_TRUE(queued_status.ok()) << queued_status.error_message();
  EXPECT_EQ(server->runner().rows_computed(), 1);
}

TEST(PolicyServerTest, DrainAnswersEveryRequestInFlight) {
  auto server =
      StartServer(/*max_batch_size=*/16, /*max_queue_delay_us=*/300000);
  auto stub = Connect(*server);
  constexpr int kInFlight = 8;
  std::vector<grpc::Status> statuses(kInFlight);
  std::vector<std::thread> calls;
  for (int i = 0; i < kInFlight; ++i) {
    calls.emplace_back([&, i] {
      v1::ActResponse response;
      statuses[i] =
          Call(*stub, MakeRequest("drain-" + std::to_string(i), i), &response);
    });
  }
  // Drain only once all of them wait in the queue for their batch.
  for (int i = 0; i < 2000 && server->queue_depth() < kInFlight; ++i) {
    std::this_thread::sleep_for(std::chrono::milliseconds(1));
  }
  ASSERT_EQ(server->queue_depth(), size_t{kInFlight});
  server->Drain(absl::Seconds(10));
  for (auto& t : calls) t.join();
  for (int i = 0; i < kInFlight; ++i) {
    EXPECT_TRUE(statuses[i].ok()) << i << ": " << statuses[i].error_message();
  }
  EXPECT_EQ(server->runner().rows_computed(), kInFlight);
}

TEST(PolicyServerTest, HealthIsServingOnlyBetweenWarmupAndDrain) {
  auto server = StartServer(4, 0);
  EXPECT_FALSE(server->serving());
  ASSERT_TRUE(server->Warmup().ok());
  EXPECT_TRUE(server->serving());
  server->Drain(absl::Seconds(1));
  EXPECT_FALSE(server->serving());
}

TEST(PolicyServerTest, ModelInfoDescribesTheServedModel) {
  auto server = StartServer(4, 0);
  auto stub = Connect(*server);
  grpc::ClientContext context;
  v1::ModelInfo info;
  ASSERT_TRUE(stub->GetModelInfo(&context, {}, &info).ok());
  EXPECT_EQ(info.config_name(), "tiny");
  EXPECT_EQ(info.fingerprint(), server->model().fingerprint());
  EXPECT_EQ(info.action_horizon(), 10u);
  EXPECT_EQ(info.action_dim(), 32u);
  EXPECT_EQ(info.physical_dims_size(), 7);
}

}  // namespace
}  // namespace gcvla
